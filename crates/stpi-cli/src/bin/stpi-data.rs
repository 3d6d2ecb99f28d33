//! `stpi-data`: look at training data the way the trainer will see it.

use std::num::NonZeroUsize;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use stpi_data::check::{Mapping, check, detect};
use stpi_data::config::{DataFile, StateInput};
use stpi_data::image_io::RgbImage;
use stpi_data::loader::{LoaderConfig, Mixture};
use stpi_data::normalize::{DimStats, Gathered, NormStats, all_cores, state_stats};
use stpi_data::preview::Preview;
use stpi_data::sample::{Sample, SampleConfig};
use stpi_data::source::SampleSource;
use stpi_data::state::StateText;
use stpi_data::subtasks::SubtaskMode;
use stpi_data::tokenize::{TextTokenizer, TokenSlot};
use stpi_data::{DataError, Location};

#[derive(Parser)]
#[command(
    name = "stpi-data",
    version,
    about = "Check, inspect and summarise ST-π training data (LeRobot v2.1/v3.0, DROID RLDS, ScanNet + ScanRefer)",
    long_about = "Check, inspect and summarise ST-π training data.\n\n\
        Datasets are read in their published formats: LeRobot v2.1/v3.0 folders (meta/info.json), \
        DROID RLDS TFRecord shards, and ScanNet scenes with ScanRefer/Scan2Cap JSON. Episode \
        datasets take their sub-tasks from the sidecar meta/subtasks.jsonl (SPEC §5.1), or, with \
        `subtasks = \"episode\"` on the source, use each episode as one sub-task.\n\n\
        A config is a training config (its `[model]` gives the sample shape, its `[data]` the \
        sources) or a plain data config holding only `seed`, `[model]` and `[data]`; includes \
        are followed as the trainer follows them.\n\n\
        Typical use:\n  \
        stpi-data check datasets/lerobot_v30_star\n  \
        stpi-data check --config configs/stage3.toml\n  \
        stpi-data sample configs/smoke/stage3.toml --index 0 --json\n  \
        stpi-data sample datasets/fixtures.toml --index 3 --tokenizer datasets/tokenizer/tokenizer.json\n  \
        stpi-data stats configs/smoke/stage3.toml --out norm_stats.json\n  \
        stpi-data preview datasets/lerobot_v30_star --index 5 --out sheet.png"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Validate a dataset: every episode, frame counts, feature shapes, non-finite values,
    /// sidecar ranges and overlaps, decodable images and videos. Lists every problem found
    /// and exits non-zero if there was any. On a bare dataset it prints the feature mapping it
    /// guessed and what is left to set (not problems); with --config every gap is a problem.
    /// A missing sidecar is a problem where the source has `subtasks = "sidecar"` (the
    /// default); a bare dataset without one is checked with `subtasks = "episode"`. Inputs a
    /// config names that do not exist here (a paper-scale dataset) are warnings, not problems.
    Check {
        /// A dataset folder (LeRobot root, RLDS shard folder or ScanNet root), or a config
        /// (training or data) with --config to check all its sources with their exact settings.
        dataset: PathBuf,
        /// Treat DATASET as a config (TOML) and check each of its sources.
        #[arg(long)]
        config: bool,
    },
    /// Print the training targets of one sample: instruction, sub-task descriptions, boxes,
    /// durations, action chunk and every mask.
    Sample {
        /// A training or data config: `[model]` gives the shape, `[data]` the sources.
        config: PathBuf,
        /// Sample number, counting the config's sources one after another in file order.
        #[arg(long, default_value_t = 0)]
        index: usize,
        /// Print the sample as JSON instead of a readable summary.
        #[arg(long)]
        json: bool,
        /// Also show the token slots the model reads (SPEC §3.5): the instruction and each
        /// prompt's caption, with their masks and how many tokens did not fit.
        #[arg(long, value_name = "TOKENIZER_JSON")]
        tokenizer: Option<PathBuf>,
        /// Instruction slot width (`max_text_tokens`) for --tokenizer [default: 48, or π0.5's
        /// 200 with `[model] state = "tokens"`].
        #[arg(long)]
        instruction_tokens: Option<usize>,
        /// Caption slot width (EOS included) for --tokenizer.
        #[arg(long, default_value_t = 16)]
        caption_tokens: usize,
    },
    /// Compute action normalisation statistics (mean, std, q01, q99 per dimension) over every
    /// valid action step of the config's episode sources, and warn about near-constant
    /// dimensions that would blow up quantile normalisation. Sources with a `state` table add
    /// `state` statistics over every frame a sample can start at. Only the episodes' tables
    /// are read, never their images or videos.
    Stats {
        /// A training or data config.
        config: PathBuf,
        /// Where to write norm_stats.json.
        #[arg(long, default_value = "norm_stats.json")]
        out: PathBuf,
        /// Threads reading episodes in parallel [default: one per core]; the statistics are
        /// the same for any number.
        #[arg(long)]
        workers: Option<NonZeroUsize>,
    },
    /// Draw one sample as a PNG contact sheet: rows are the window frames oldest → current,
    /// columns the views, each frame letterboxed as the model sees it, under a header with the
    /// instruction and the current sub-task.
    Preview {
        /// A dataset folder (as for `check`), or a config (a `.toml` file), whose `[model]`
        /// shape then gives the window, views and tile size.
        dataset: PathBuf,
        /// Sample number, counting a config's sources one after another in file order.
        #[arg(long, default_value_t = 0)]
        index: usize,
        /// Where to write the PNG.
        #[arg(long, default_value = "sheet.png")]
        out: PathBuf,
        /// Tile side in pixels (default: the config's image_size, else 224).
        #[arg(long)]
        tile: Option<u32>,
    },
}

fn progress(message: &str) -> ProgressBar {
    let bar = ProgressBar::new(0).with_message(message.to_string());
    if let Ok(style) = ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} ({eta})") {
        bar.set_style(style.progress_chars("=> "));
    }
    bar
}

fn run_check(path: &Path, is_config: bool) -> Result<bool, DataError> {
    let (sources, mapping) = if is_config {
        let file = DataFile::load(path)?;
        for missing in file.missing_inputs() {
            println!("warning: {missing} (not checked)");
        }
        if file.data.sources.is_empty() {
            println!(
                "note: {}: no [[data.sources]], nothing to check",
                path.display()
            );
        }
        let present = file.data.sources.into_iter().filter(|s| s.path().exists());
        (present.collect(), Mapping::Config)
    } else {
        (vec![detect(path)?], Mapping::Guessed)
    };
    let mut clean = true;
    for source in &sources {
        let report = check(source, mapping, &progress("episodes"));
        println!("{} dataset {}", report.kind, report.dataset.display());
        println!(
            "  {} episodes, {} frames, {} samples",
            report.episodes, report.frames, report.samples
        );
        if !report.mapping.is_empty() {
            let how = match mapping {
                Mapping::Guessed => "guessed without a config; paste into a [[data.sources]] table",
                Mapping::Config => "from the config, left-out roles guessed",
            };
            println!("  mapping ({how}):");
            for line in &report.mapping {
                println!("    {line}");
            }
        }
        for gap in &report.to_set {
            println!("  to set: {gap}");
        }
        for note in &report.notes {
            println!("  note: {note}");
        }
        if report.problems.is_empty() {
            println!("  no problems found");
        } else {
            clean = false;
            println!("  {} problem(s):", report.problems.len());
            for p in &report.problems {
                println!("  - {p}");
            }
        }
    }
    Ok(clean)
}

/// The source holding sample `index` of a mixture, and the index within it.
fn locate<'a>(
    mixture: &'a Mixture,
    index: usize,
    path: &Path,
) -> Result<(&'a dyn SampleSource, usize), DataError> {
    let mut rest = index;
    for (source, _) in &mixture.sources {
        if rest < source.len() {
            return Ok((source.as_ref(), rest));
        }
        rest -= source.len();
    }
    Err(DataError::invalid(
        Location::at(path).field("--index"),
        format!("a sample below {}", index - rest),
        index.to_string(),
    ))
}

/// How `sample --tokenizer` slots the text.
struct Slots {
    tokenizer: TextTokenizer,
    instruction: Option<usize>,
    caption: usize,
}

/// The instruction's token slot and each prompt's caption slot.
type Tokens = (TokenSlot, Vec<TokenSlot>);

fn run_sample(
    path: &Path,
    index: usize,
    json: bool,
    slots: Option<Slots>,
) -> Result<(), DataError> {
    let file = DataFile::load(path)?;
    for source in &file.data.sources {
        if source.subtasks() == Some(SubtaskMode::Episode) {
            // stderr, so that --json output stays one document.
            eprintln!(
                "note: {}: {}",
                source.path().display(),
                SubtaskMode::Episode.describe()
            );
        }
    }
    let mixture = file.data.open_sources()?;
    let (source, i) = locate(&mixture, index, path)?;
    let sample_config = file.sample_config();
    let (sample, _) = source.sample(i, &sample_config)?;
    let state = state_text(&file, &sample)?;
    let tokens = match &slots {
        None => None,
        Some(s) => Some((
            match &state {
                Some(state) => s
                    .tokenizer
                    .state_instruction(&state.text, s.instruction.unwrap_or(200))?,
                None => s
                    .tokenizer
                    .instruction(&sample.instruction, s.instruction.unwrap_or(48))?,
            },
            sample
                .prompts
                .iter()
                .map(|p| s.tokenizer.caption(&p.description, s.caption))
                .collect::<Result<Vec<_>, _>>()?,
        )),
    };
    let out = match json {
        true => sample_json(path, &sample, state.as_ref(), tokens.as_ref())?,
        false => summary(
            source.root(),
            &sample,
            sample_config.action_dim,
            state.as_ref(),
            tokens.as_ref(),
        ),
    };
    print_all(&out);
    Ok(())
}

/// The sample's state as the model reads it under `[model] state = "tokens"`; `None` when the
/// model reads no state or the sample has none (ScanNet).
fn state_text(file: &DataFile, sample: &Sample) -> Result<Option<StateText>, DataError> {
    if file.state == StateInput::None || sample.state.is_empty() {
        return Ok(None);
    }
    let stats = state_stats(&file.data, &progress("episodes"))?.ok_or_else(|| {
        DataError::invalid(
            Location::at(file.path()).field("data.norm_stats"),
            "a `state` entry for [model] state = \"tokens\" (`stpi-data stats` writes one)",
            "none",
        )
    })?;
    let state = StateText::new(
        &sample.instruction,
        &sample.state,
        &stats,
        file.data.normalization,
    );
    Ok(Some(state))
}

/// `sample --json`: the sample, with the state as the model reads it under `state_tokens` and
/// its token slots under `tokens` when asked for.
fn sample_json(
    path: &Path,
    sample: &Sample,
    state: Option<&StateText>,
    tokens: Option<&Tokens>,
) -> Result<String, DataError> {
    let mut value = serde_json::to_value(sample)
        .map_err(|e| DataError::malformed(Location::at(path), "JSON output", e))?;
    if let Some(state) = state {
        value["state_tokens"] = serde_json::json!(state);
    }
    if let Some((instruction, captions)) = tokens {
        value["tokens"] = serde_json::json!({ "instruction": instruction, "captions": captions });
    }
    let mut out = serde_json::to_string_pretty(&value)
        .map_err(|e| DataError::malformed(Location::at(path), "JSON output", e))?;
    out.push('\n');
    Ok(out)
}

/// `sample` without `--json`: one line per target, action rows cut to their 8 real dims.
fn summary(
    root: &Path,
    sample: &Sample,
    dim: usize,
    state: Option<&StateText>,
    tokens: Option<&Tokens>,
) -> String {
    let mut out = String::new();
    let mut line = |text: String| {
        out.push_str(&text);
        out.push('\n');
    };
    line(format!("dataset      {}", root.display()));
    line(format!(
        "episode      {}  frame {}",
        sample.episode, sample.frame
    ));
    line(format!("instruction  {:?}", sample.instruction));
    line(format!(
        "window       frames {:?}  t {:?} s",
        sample.window_frames, sample.timestamps
    ));
    if !sample.state.is_empty() {
        line(format!("state        {:?}", sample.state));
    }
    if let Some(state) = state {
        line(format!("state bins   {:?}", state.bins));
        line(format!("state text   {:?}", state.text));
    }
    for (k, p) in sample.prompts.iter().enumerate() {
        line(match p.valid {
            false => format!("prompt {}     (padding)", k + 1),
            true => format!(
                "prompt {}     {:?}  target {:?} mask {:?}  duration {:.3} s{}",
                k + 1,
                p.description,
                p.spatial,
                p.spatial_mask,
                p.duration_s,
                if p.duration_mask { "" } else { " (masked)" }
            ),
        });
    }
    for (h, valid) in sample.actions.step_mask.iter().enumerate() {
        let row = &sample.actions.values[h * dim..h * dim + 8];
        line(match valid {
            true => format!("action {h:<3}   {row:?}"),
            false => format!("action {h:<3}   (masked)"),
        });
    }
    if let Some((instruction, captions)) = tokens {
        let show = |slot: &TokenSlot| {
            let valid: Vec<u32> = slot.ids[..slot.len()].to_vec();
            let cut = match slot.truncated {
                0 => String::new(),
                n => format!("  ({n} token(s) did not fit)"),
            };
            format!("{valid:?} + {} pad{cut}", slot.ids.len() - slot.len())
        };
        line(format!("tokens       instruction {}", show(instruction)));
        for (k, (slot, prompt)) in captions.iter().zip(&sample.prompts).enumerate() {
            line(match prompt.valid {
                true => format!("tokens       caption {} {}", k + 1, show(slot)),
                false => format!("tokens       caption {} (padding, masked)", k + 1),
            });
        }
    }
    out
}

/// Writes `text` to stdout; a closed pipe (`stpi-data sample … | head`) ends the output quietly
/// instead of panicking as `println!` does.
fn print_all(text: &str) {
    use std::io::Write;
    let mut stdout = std::io::stdout().lock();
    if let Err(e) = stdout
        .write_all(text.as_bytes())
        .and_then(|()| stdout.flush())
        && e.kind() != std::io::ErrorKind::BrokenPipe
    {
        eprintln!("error: writing to stdout: {e}");
    }
}

/// `preview`: the data library gathers the sheet's contents, stpi-plot draws them.
fn run_preview(
    path: &Path,
    index: usize,
    out: &Path,
    tile: Option<u32>,
) -> Result<(), Box<dyn std::error::Error>> {
    let is_config = path.extension().is_some_and(|e| e == "toml");
    let (mixture, sample_config, loader) = if is_config {
        let file = DataFile::load(path)?;
        let mixture = file.data.open_sources()?;
        (mixture, file.sample_config(), file.loader_config())
    } else {
        let source = detect(path)?.open()?;
        let mixture = Mixture {
            sources: vec![(source, 1.0)],
        };
        // A bare dataset shows every view it has.
        let loader = LoaderConfig {
            views: usize::MAX,
            ..LoaderConfig::default()
        };
        (mixture, SampleConfig::paper(), loader)
    };
    let tile = tile.unwrap_or(loader.image_size);
    if tile == 0 {
        return Err(DataError::invalid(
            Location::at(path).field("--tile"),
            "a tile of at least 1 pixel",
            "0",
        )
        .into());
    }
    let (source, i) = locate(&mixture, index, path)?;
    let preview = Preview::load(source, i, &sample_config, loader.views, tile)?;
    let picture = |img: RgbImage| stpi_plot::Image {
        width: img.width,
        height: img.height,
        data: img.data,
    };
    let columns: Vec<Vec<stpi_plot::Image>> = preview
        .tiles
        .into_iter()
        .map(|view| view.into_iter().map(picture).collect())
        .collect();
    let sheet = stpi_plot::contact_sheet(&preview.text, &preview.rows, &columns, tile);
    stpi_plot::write_png(out, &sheet)?;
    println!("wrote {} ({}x{})", out.display(), sheet.width, sheet.height);
    Ok(())
}

const ACTION_NAMES: [&str; 8] = ["dx", "dy", "dz", "drx", "dry", "drz", "gripper", "dt"];

fn run_stats(path: &Path, out: &Path, workers: usize) -> Result<(), DataError> {
    let file = DataFile::load(path)?;
    let Gathered {
        actions: rows,
        states,
    } = Gathered::of(&file.data, workers, &progress("episodes"))?;
    if rows.is_empty() {
        return Err(DataError::invalid(
            Location::at(path).field("data.sources"),
            "an episode source with action steps",
            "none",
        ));
    }
    let steps = rows.len();
    let stats = DimStats::compute(rows);
    for d in stats.near_constant() {
        eprintln!(
            "warning: action dim {d} ({}) is near-constant (q01 {:.3e}, q99 {:.3e}, std {:.3e}): \
             quantile normalisation would amplify its noise; consider z-score or fixing the stats",
            ACTION_NAMES[d], stats.q01[d], stats.q99[d], stats.std[d]
        );
    }
    let mut entries = vec![("actions".to_string(), stats)];
    if !states.is_empty() {
        let stats = DimStats::compute(states);
        for d in stats.near_constant() {
            eprintln!(
                "note: state dim {d} is near-constant (q01 {:.3e}, q99 {:.3e}): its bins will \
                 follow its noise",
                stats.q01[d], stats.q99[d]
            );
        }
        entries.push(("state".to_string(), stats));
    }
    let file = NormStats {
        norm_stats: entries.into_iter().collect(),
    };
    let text = serde_json::to_string_pretty(&file)
        .map_err(|e| DataError::malformed(Location::at(out), "JSON output", e))?;
    std::fs::write(out, text).map_err(|e| DataError::io(Location::at(out), e))?;
    println!("wrote {} ({steps} action steps)", out.display());
    Ok(())
}

fn main() -> ExitCode {
    stpi_cli::pipe::end_on_closed_pipe();
    let cli = Cli::parse();
    // Every command but `preview` fails with the data library's error; `preview` can also fail
    // drawing or writing the picture.
    let result: Result<bool, Box<dyn std::error::Error>> = match cli.command {
        Command::Check { dataset, config } => run_check(&dataset, config).map_err(Into::into),
        Command::Sample {
            config,
            index,
            json,
            tokenizer,
            instruction_tokens,
            caption_tokens,
        } => tokenizer
            .map(|path| {
                TextTokenizer::open(&path).map(|tokenizer| Slots {
                    tokenizer,
                    instruction: instruction_tokens,
                    caption: caption_tokens,
                })
            })
            .transpose()
            .and_then(|slots| run_sample(&config, index, json, slots))
            .map(|()| true)
            .map_err(Into::into),
        Command::Stats {
            config,
            out,
            workers,
        } => {
            let workers = workers.map_or_else(all_cores, NonZeroUsize::get);
            run_stats(&config, &out, workers)
                .map(|()| true)
                .map_err(Into::into)
        }
        Command::Preview {
            dataset,
            index,
            out,
            tile,
        } => run_preview(&dataset, index, &out, tile).map(|()| true),
    };
    match result {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => ExitCode::FAILURE,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
