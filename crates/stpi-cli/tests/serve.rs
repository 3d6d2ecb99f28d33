//! `stpi-serve` driven by openpi's own client (`openpi-client` from PyPI) on a smoke stage-3
//! checkpoint trained here: `scripts/serve_client_check.py` runs 20 sequential infers, resets,
//! every malformed request kind, a request over the size limit, two clients at once and clients
//! that leave mid-request, then 4 clients at once for a bounded time; the server must still be
//! up afterwards. Everything goes to 127.0.0.1.
//!
//! The client lives in a venv outside the repository (`STPI_OPENPI_CLIENT_VENV`, default
//! `~/.cache/stpi/openpi-client`; `scripts/openpi_client_venv.sh` makes it). Without it the test
//! skips with a note, except under CI (`CI` set, as `.ci/run` runs), where it fails.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

mod support;

use support::{root, scratch, text};

const TRAIN: &str = env!("CARGO_BIN_EXE_stpi-train");
const SERVE: &str = env!("CARGO_BIN_EXE_stpi-serve");
const KEY: &str = "test-key";
const LIMIT: &str = "2000000";

/// The venv's python, or `None` (after a note) where it is absent outside CI.
fn client_python() -> Option<PathBuf> {
    let venv = std::env::var_os("STPI_OPENPI_CLIENT_VENV").map_or_else(
        || {
            let home = std::env::var_os("HOME").expect("HOME or STPI_OPENPI_CLIENT_VENV is set");
            Path::new(&home).join(".cache/stpi/openpi-client")
        },
        PathBuf::from,
    );
    let python = venv.join("bin/python");
    if python.exists() {
        return Some(python);
    }
    assert!(
        std::env::var_os("CI").is_none(),
        "CI is set but {} does not exist: .ci/run makes it with scripts/openpi_client_venv.sh",
        python.display()
    );
    eprintln!(
        "skipped: no openpi-client venv at {} (make it with scripts/openpi_client_venv.sh)",
        venv.display()
    );
    None
}

/// A running server, killed when dropped.
struct Served {
    child: Child,
    port: u16,
}

impl Drop for Served {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// `stpi-serve` on a free port of 127.0.0.1, once it says it is listening.
fn serve(checkpoint: &Path, extra: &[&str]) -> Served {
    let mut child = Command::new(SERVE)
        .args(["--checkpoint", checkpoint.to_str().unwrap(), "--port", "0"])
        .args(extra)
        .current_dir(root())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let port = line
        .trim()
        .strip_prefix("stpi-serve: listening on ws://127.0.0.1:")
        .unwrap_or_else(|| panic!("unexpected first line {line:?}"))
        .parse()
        .unwrap();
    Served { child, port }
}

fn trained_run() -> PathBuf {
    let run = scratch("serve", "run").join("stage3");
    let out = Command::new(TRAIN)
        .args(["--config", "configs/smoke/stage3.toml", "--run-dir"])
        .arg(&run)
        .current_dir(root())
        .output()
        .unwrap();
    assert!(out.status.success(), "training failed:\n{}", text(&out));
    run
}

fn drive(python: &Path, port: u16, args: &[&str]) -> String {
    let out = Command::new(python)
        .arg("scripts/serve_client_check.py")
        .args([
            "--port",
            &port.to_string(),
            "--api-key",
            KEY,
            "--deadline",
            "300",
        ])
        .args(args)
        .current_dir(root())
        .output()
        .unwrap();
    let said = text(&out);
    assert!(out.status.success(), "{args:?} failed:\n{said}");
    said
}

#[test]
fn openpi_client_drives_the_server() {
    let Some(python) = client_python() else {
        return;
    };
    let run = trained_run();
    let mut served = serve(
        &run,
        &[
            "--api-key",
            KEY,
            "--max-request-bytes",
            LIMIT,
            "--steps",
            "2",
        ],
    );
    let said = drive(
        &python,
        served.port,
        &["checks", "--max-request-bytes", LIMIT],
    );
    assert!(said.contains("all checks passed"), "{said}");
    // Issue 20 asks for 60 s; CI runs 8 (README, "Serving", has the 60 s command).
    let said = drive(
        &python,
        served.port,
        &["load", "--clients", "4", "--seconds", "8"],
    );
    assert!(
        said.contains("every one answered, in order per client"),
        "{said}"
    );
    assert!(
        served.child.try_wait().unwrap().is_none(),
        "the server ended"
    );
}

#[test]
fn mapping_files_are_checked_before_serving() {
    let dir = scratch("serve", "mapping");
    let file = dir.join("mapping.toml");
    std::fs::write(&file, "views = [\"cam\"]\ncamera = \"x\"\n").unwrap();
    let out = Command::new(SERVE)
        .args(["--checkpoint", "no-such-run", "--observation"])
        .arg(&file)
        .output()
        .unwrap();
    let said = text(&out);
    assert!(!out.status.success());
    assert!(
        said.contains("--observation") && said.contains("mapping.toml") && said.contains("camera"),
        "{said}"
    );
    let out = Command::new(SERVE)
        .args(["--checkpoint", "no-such-run", "--observation", "libero"])
        .output()
        .unwrap();
    assert!(text(&out).contains("--checkpoint"), "{}", text(&out));
}
