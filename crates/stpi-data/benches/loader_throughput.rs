//! Samples per second of the full loader — decode, window, preprocess, batch — on the fixture
//! datasets (or the data config given) at W = 4, V = 2, 224², plus a single-thread breakdown of
//! where the time goes, over at most 200 samples per source in an order that hops episodes.
//! Run: `cargo bench -p stpi-data [-- CONFIG]` (release profile; the dev profile decodes AV1 far
//! slower), e.g. `-- /work/bench/lerobot_bench/stpi.toml` (scripts/data/make_lerobot_bench.py).

use std::path::PathBuf;
use std::time::Instant;

use stpi_data::config::DataFile;
use stpi_data::image_io::{RgbImage, frames_rgb};
use stpi_data::loader::{Cursor, Loader, LoaderConfig};
use stpi_data::preprocess::resize_with_pad;
use stpi_data::{DataError, Location};

fn main() -> Result<(), DataError> {
    // `cargo bench` passes `--bench`; the first other argument is the config.
    let path = std::env::args()
        .skip(1)
        .find(|a| !a.starts_with("--"))
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../datasets/fixtures.toml")
        });
    let file = DataFile::load(&path)?;
    let mut sample_config = file.sample_config();
    sample_config.window = 4;
    let loader_config = LoaderConfig {
        batch_size: 8,
        workers: std::thread::available_parallelism().map_or(2, |n| n.get()),
        prefetch: 8,
        views: 2,
        image_size: 224,
        ..file.loader_config()
    };

    // Single-thread breakdown over every sample of every source once.
    let mixture = file.data.open_sources()?;
    let (mut targets, mut decode, mut resize, mut n) = (0.0, 0.0, 0.0, 0usize);
    for (source, _) in &mixture.sources {
        // Hops across episodes as a shuffled order does (a prime stride over the samples).
        let n_here = source.len().min(200);
        for i in (0..n_here).map(|k| k * 104_729 % source.len()) {
            let t0 = Instant::now();
            let (sample, episode) = source.sample(i, &sample_config)?;
            let t1 = Instant::now();
            let mut images: Vec<RgbImage> = Vec::new();
            for view in episode.views.iter().take(loader_config.views) {
                let at = Location::at(&episode.source);
                images.extend(frames_rgb(&view.frames, &at, &sample.window_frames)?);
            }
            let t2 = Instant::now();
            for img in &images {
                std::hint::black_box(resize_with_pad(img, loader_config.image_size));
            }
            let t3 = Instant::now();
            targets += (t1 - t0).as_secs_f64();
            decode += (t2 - t1).as_secs_f64();
            resize += (t3 - t2).as_secs_f64();
            n += 1;
        }
    }
    println!("single thread, {n} samples (W = 4, V = 2, 224²), per sample:");
    println!("  targets   {:8.3} ms", 1e3 * targets / n as f64);
    println!("  decode    {:8.3} ms", 1e3 * decode / n as f64);
    println!("  resize    {:8.3} ms", 1e3 * resize / n as f64);

    // The full loader with its worker threads.
    let workers = loader_config.workers;
    let mut loader = Loader::start(
        file.data.open_sources()?,
        sample_config.clone(),
        loader_config.clone(),
        Cursor::default(),
    )?;
    let warmup = 4;
    for _ in 0..warmup {
        loader.next_batch()?;
    }
    let batches = 40;
    let t0 = Instant::now();
    let mut samples = 0;
    for _ in 0..batches {
        samples += loader.next_batch()?.samples.len();
    }
    let secs = t0.elapsed().as_secs_f64();
    println!(
        "loader, {workers} workers, batch 8: {:.1} samples/s ({samples} samples in {secs:.2} s)",
        samples as f64 / secs
    );
    Ok(())
}
