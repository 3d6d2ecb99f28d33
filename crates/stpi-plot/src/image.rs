//! The pictures this crate makes, and their PNG encoding.

use std::path::Path;

use crate::PlotError;

/// An 8-bit RGB picture: rows top to bottom, 3 bytes a pixel.
#[derive(Debug, Clone, PartialEq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

/// Writes `image` to `path` as an 8-bit RGB PNG. The file is encoded in memory first, so a
/// failed write is reported as one, not lost in a buffered writer's drop.
pub fn write_png(path: &Path, image: &Image) -> Result<(), PlotError> {
    let mut bytes = Vec::new();
    let mut encoder = png::Encoder::new(&mut bytes, image.width, image.height);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    let encode = |source| PlotError::Encode {
        path: path.to_path_buf(),
        source,
    };
    let mut writer = encoder.write_header().map_err(encode)?;
    writer.write_image_data(&image.data).map_err(encode)?;
    writer.finish().map_err(encode)?;
    std::fs::write(path, bytes).map_err(|source| PlotError::Write {
        path: path.to_path_buf(),
        source,
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use std::path::PathBuf;

    pub(crate) fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("stpi-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    fn decode(path: &Path) -> Image {
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
        let mut reader = decoder.read_info().unwrap();
        let mut data = vec![0; reader.output_buffer_size().unwrap()];
        let info = reader.next_frame(&mut data).unwrap();
        assert_eq!(info.color_type, png::ColorType::Rgb);
        assert_eq!(info.bit_depth, png::BitDepth::Eight);
        data.truncate(info.buffer_size());
        Image {
            width: info.width,
            height: info.height,
            data,
        }
    }

    #[test]
    fn a_png_reads_back_as_the_same_pixels() {
        let image = Image {
            width: 3,
            height: 2,
            data: (0..18).map(|i| i * 14).collect(),
        };
        let path = scratch("roundtrip.png");
        write_png(&path, &image).unwrap();
        assert_eq!(decode(&path), image);
    }

    #[test]
    fn an_unwritable_output_names_the_file() {
        let path = scratch("no-such-dir").join("x.png");
        let image = Image {
            width: 1,
            height: 1,
            data: vec![0; 3],
        };
        let err = write_png(&path, &image).unwrap_err().to_string();
        assert!(
            err.contains("no-such-dir") && err.contains("writing"),
            "{err}"
        );
        let short = Image {
            data: vec![0; 2],
            ..image
        };
        let err = write_png(&scratch("short.png"), &short).unwrap_err();
        assert!(matches!(err, PlotError::Encode { .. }), "{err}");
    }
}
