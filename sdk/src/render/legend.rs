//! Legends: a panel of colour swatches with names.

use super::canvas::Canvas;
use super::font;
use super::palette;

/// Text scale of legend entries.
const SCALE: usize = 2;
/// Inner padding, pixels.
const PAD: usize = 8;
/// Swatch edge, pixels.
const SWATCH: usize = 14;
/// Gap between swatch and name, pixels.
const GAP: usize = 8;
/// Row pitch, pixels.
const ROW: usize = 20;

/// The (width, height) in pixels of the legend [`legend`] draws for `entries`.
pub fn legend_size(entries: &[(&str, [u8; 3])]) -> (usize, usize) {
    let text = entries.iter().map(|(name, _)| font::text_width(name, SCALE)).max().unwrap_or(0);
    let width = PAD + SWATCH + GAP + text + PAD;
    let height = PAD + entries.len() * ROW - if entries.is_empty() { 0 } else { ROW - SWATCH } + PAD;
    (width, height)
}

/// Draws a legend panel with its top-left corner at (x, y): one row per entry, a swatch of the
/// entry's colour and its name. Returns the panel's (width, height) in pixels.
pub fn legend(canvas: &mut Canvas, entries: &[(&str, [u8; 3])], x: i64, y: i64) -> (usize, usize) {
    let (w, h) = legend_size(entries);
    canvas.fill_rect(x, y, w, h, palette::PANEL);
    canvas.stroke_rect(x, y, w, h, palette::PANEL_BORDER);
    for (i, (name, colour)) in entries.iter().enumerate() {
        let top = y + (PAD + i * ROW) as i64;
        let left = x + PAD as i64;
        canvas.fill_rect(left, top, SWATCH, SWATCH, *colour);
        canvas.stroke_rect(left, top, SWATCH, SWATCH, palette::PANEL_BORDER);
        let text_top = top + (SWATCH as i64 - (font::GLYPH_HEIGHT * SCALE) as i64) / 2;
        canvas.draw_text(left + (SWATCH + GAP) as i64, text_top, name, palette::FOREGROUND, SCALE);
    }
    (w, h)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn legend_draws_swatches_inside_its_size() {
        let entries = [("divider", [255, 0, 0]), ("boundary", [0, 0, 255])];
        let (w, h) = legend_size(&entries);
        let mut c = Canvas::new(w + 20, h + 20, [0; 3]);
        assert_eq!(legend(&mut c, &entries, 10, 10), (w, h));
        // Swatch centres carry the entry colours.
        let cx = 10 + (PAD + SWATCH / 2) as i64;
        assert_eq!(c.get(cx, 10 + (PAD + SWATCH / 2) as i64), Some([255, 0, 0]));
        assert_eq!(c.get(cx, 10 + (PAD + ROW + SWATCH / 2) as i64), Some([0, 0, 255]));
        // Nothing drawn outside the panel.
        for y in 0..c.height() as i64 {
            for x in 0..c.width() as i64 {
                let inside = (10..10 + w as i64).contains(&x) && (10..10 + h as i64).contains(&y);
                if !inside {
                    assert_eq!(c.get(x, y), Some([0; 3]), "({x}, {y})");
                }
            }
        }
        // Text pixels exist.
        let fg = (0..c.height() as i64)
            .flat_map(|y| (0..c.width() as i64).map(move |x| (x, y)))
            .filter(|&(x, y)| c.get(x, y) == Some(palette::FOREGROUND))
            .count();
        assert!(fg > 50, "{fg}");
    }
}
