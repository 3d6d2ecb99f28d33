//! Contact sheets: square tiles in a grid under a text header, with a label before each row.
//! `stpi-data preview` lays out one sample this way (rows are window frames, columns views); the
//! caller brings the text, the labels and the tiles.

use crate::Image;
use crate::canvas::Canvas;
use crate::font::{ADVANCE, GLYPH_H, LINE};

/// Space around and between tiles, and around the text.
const GAP: usize = 4;
/// Row labels get this many characters' room.
const LABEL_CHARS: usize = 4;
const TEXT: [u8; 3] = [255, 255, 255];
const BACKGROUND: [u8; 3] = [32, 32, 32];

/// The sheet for `columns[c][r]`, the tile of column c in row r (a short column leaves its last
/// rows empty), each drawn in a `tile`² cell. The header holds `text`, each paragraph wrapped to
/// the sheet's width; `row_labels` has one label per row. The sheet is `GAP + label + C·(tile +
/// GAP)` wide and `header + R·(tile + GAP)` high, where the label column holds 4 characters.
pub fn contact_sheet(
    text: &[String],
    row_labels: &[String],
    columns: &[Vec<Image>],
    tile: u32,
) -> Image {
    let size = tile as usize;
    let label_w = LABEL_CHARS * ADVANCE + GAP;
    let width = GAP + label_w + columns.len().max(1) * (size + GAP);
    let chars = (width - 2 * GAP) / ADVANCE;
    let lines: Vec<String> = text.iter().flat_map(|t| wrap(t, chars)).collect();
    let header = GAP + lines.len() * LINE + GAP;
    let height = header + row_labels.len() * (size + GAP);
    let mut canvas = Canvas::new(width, height, BACKGROUND);
    for (i, line) in lines.iter().enumerate() {
        canvas.text(GAP, GAP + i * LINE, line, TEXT);
    }
    for (r, label) in row_labels.iter().enumerate() {
        let y = header + r * (size + GAP);
        let label_at = y + (size / 2).saturating_sub(GLYPH_H / 2);
        canvas.text(GAP, label_at, label, TEXT);
        for (c, column) in columns.iter().enumerate() {
            if let Some(image) = column.get(r) {
                draw_tile(&mut canvas, GAP + label_w + c * (size + GAP), y, image);
            }
        }
    }
    canvas.into_image()
}

/// Draws `image` with its top-left corner at (x, y).
fn draw_tile(canvas: &mut Canvas, x: usize, y: usize, image: &Image) {
    let width = image.width as usize;
    for (i, rgb) in image.data.chunks_exact(3).enumerate() {
        canvas.put(x + i % width, y + i / width, [rgb[0], rgb[1], rgb[2]]);
    }
}

/// Splits `text` into lines of at most `width` characters, at spaces where it can.
fn wrap(text: &str, width: usize) -> Vec<String> {
    let width = width.max(1);
    let mut lines = Vec::new();
    for paragraph in text.split('\n') {
        let mut line = String::new();
        for word in paragraph.split(' ') {
            let mut word: Vec<char> = word.chars().collect();
            // Words longer than a line are cut into line-sized pieces.
            while word.len() > width {
                if !line.is_empty() {
                    lines.push(std::mem::take(&mut line));
                }
                lines.push(word.drain(..width).collect());
            }
            let used = line.chars().count();
            if used > 0 && used + 1 + word.len() > width {
                lines.push(std::mem::take(&mut line));
            }
            if !line.is_empty() {
                line.push(' ');
            }
            line.extend(word);
        }
        lines.push(line);
    }
    lines
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_breaks_at_spaces_and_cuts_long_words() {
        assert_eq!(wrap("pick up the cup", 7), ["pick up", "the cup"]);
        assert_eq!(wrap("abcdefghij k", 4), ["abcd", "efgh", "ij k"]);
        assert_eq!(wrap("a\nb", 10), ["a", "b"]);
    }

    #[test]
    fn tiles_and_text_land_in_their_cells() {
        let red = Image {
            width: 10,
            height: 10,
            data: [200, 0, 0].repeat(100),
        };
        let columns = [vec![red.clone(), red.clone()], vec![red]];
        // 8 characters fit across: the text wraps onto two lines.
        let text = ["pick up the cup".to_string()];
        let rows = ["t-1".to_string(), "t".to_string()];
        let sheet = contact_sheet(&text, &rows, &columns, 10);
        // 4 + (4·6 + 4) + 2·(10 + 4) wide; two header lines of 10 px plus 2·4, then 2 rows.
        assert_eq!((sheet.width, sheet.height), (60, 28 + 2 * 14));
        let px = |x: usize, y: usize| {
            let o = (y * sheet.width as usize + x) * 3;
            [sheet.data[o], sheet.data[o + 1], sheet.data[o + 2]]
        };
        let (first, second) = (4 + 28, 4 + 28 + 14);
        assert_eq!(px(first, 28), [200, 0, 0]);
        assert_eq!(px(second + 9, 28 + 9), [200, 0, 0]);
        assert_eq!(px(first + 9, 28 + 14 + 9), [200, 0, 0]);
        // The short second column leaves its second cell empty.
        assert_eq!(px(second, 28 + 14), BACKGROUND);
        let white = sheet.data.chunks_exact(3).filter(|p| *p == TEXT).count();
        assert!(white > 60, "{white} text pixels");
    }
}
