//! `stpi-data preview` end to end: the binary on a fixture writes a PNG of the documented size
//! with the frames in their tiles and text in the header.

use std::path::PathBuf;
use std::process::Command;

fn datasets() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../datasets")
}

struct Sheet {
    width: usize,
    height: usize,
    rgb: Vec<u8>,
}

impl Sheet {
    fn px(&self, x: usize, y: usize) -> [u8; 3] {
        let o = (y * self.width + x) * 3;
        [self.rgb[o], self.rgb[o + 1], self.rgb[o + 2]]
    }
}

fn preview(args: &[&str], name: &str) -> Sheet {
    let dir = std::env::temp_dir().join(format!("stpi-preview-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join(name);
    let status = Command::new(env!("CARGO_BIN_EXE_stpi-data"))
        .arg("preview")
        .args(args)
        .arg("--out")
        .arg(&out)
        .status()
        .unwrap();
    assert!(status.success());
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&out).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut rgb = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut rgb).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb);
    assert_eq!(info.bit_depth, png::BitDepth::Eight);
    rgb.truncate(info.buffer_size());
    Sheet {
        width: info.width as usize,
        height: info.height as usize,
        rgb,
    }
}

const WHITE: [u8; 3] = [255, 255, 255];

#[test]
fn contact_sheet_has_the_layout_frames_and_text() {
    let root = datasets().join("lerobot_v30_star");
    let sheet = preview(
        &[root.to_str().unwrap(), "--index", "5", "--tile", "96"],
        "star.png",
    );
    // Width: 4 px margin, a 28 px label column, then 3 views of 96 px tiles each followed by a
    // 4 px gap. Height: a header of 7 text lines (episode; instruction over two lines;
    // sub-task; three view names) at 10 px plus 2·4 px margin, then W = 4 rows of tiles.
    assert_eq!(
        (sheet.width, sheet.height),
        (4 + 28 + 3 * 100, 8 + 7 * 10 + 4 * 100)
    );

    let header = 8 + 7 * 10;
    let text_pixels = (0..header)
        .flat_map(|y| (0..sheet.width).map(move |x| (x, y)))
        .filter(|&(x, y)| sheet.px(x, y) == WHITE)
        .count();
    assert!(
        text_pixels > 500,
        "only {text_pixels} text pixels in the header"
    );
    // Row labels ("t-3" … "t") sit in the label column.
    let label_pixels = (header..sheet.height)
        .flat_map(|y| (0..32).map(move |x| (x, y)))
        .filter(|&(x, y)| sheet.px(x, y) == WHITE)
        .count();
    assert!(label_pixels > 20, "only {label_pixels} label pixels");
    // The fixture's frames are bluish or greenish with a yellow bar, never the dark background:
    // the tile corners show the frame colour.
    for (row, col) in [(0, 0), (3, 2)] {
        let p = sheet.px(32 + col * 100 + 2, header + row * 100 + 2);
        assert_ne!(p, [32, 32, 32], "tile ({row}, {col}) is empty");
    }
}

#[test]
fn config_sets_views_and_bad_index_fails() {
    let config = datasets().join("fixtures.toml");
    // fixtures.toml has views = 2, so two columns of 64 px tiles.
    let sheet = preview(
        &[config.to_str().unwrap(), "--index", "0", "--tile", "64"],
        "rlds.png",
    );
    assert_eq!(sheet.width, 4 + 28 + 2 * 68);
    assert_eq!((sheet.height - 8 - 4 * 68) % 10, 0);

    let out = Command::new(env!("CARGO_BIN_EXE_stpi-data"))
        .args(["preview", config.to_str().unwrap(), "--index", "100000"])
        .arg("--out")
        .arg(std::env::temp_dir().join("stpi-preview-never.png"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("field `--index`"), "{stderr}");
}
