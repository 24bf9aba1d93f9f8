//! Histograms of metric distributions as a PNG (what `flowhoi eval` draws), with a built-in
//! 5×7 bitmap font for titles and axis labels, so no font file or system library is needed.

use crate::error::{Error, Result};
use crate::sheet::Image;

/// 5×7 glyphs, one row per byte (bit 4 is the leftmost pixel).
fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
        'A' => [0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'B' => [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E],
        'C' => [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E],
        'D' => [0x1E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x1E],
        'E' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F],
        'F' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10],
        'G' => [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F],
        'H' => [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'I' => [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F],
        'M' => [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'P' => [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10],
        'Q' => [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D],
        'R' => [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11],
        'S' => [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E],
        'T' => [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A],
        'X' => [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x0A, 0x04, 0x04, 0x04, 0x04],
        'Z' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F],
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        '.' => [0, 0, 0, 0, 0, 0x0C, 0x0C],
        '-' => [0, 0, 0, 0x1F, 0, 0, 0],
        '+' => [0, 0x04, 0x04, 0x1F, 0x04, 0x04, 0],
        '_' => [0, 0, 0, 0, 0, 0, 0x1F],
        '/' => [0x01, 0x01, 0x02, 0x04, 0x08, 0x10, 0x10],
        '%' => [0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03],
        '=' => [0, 0, 0x1F, 0, 0x1F, 0, 0],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        ':' => [0, 0x0C, 0x0C, 0, 0x0C, 0x0C, 0],
        _ => [0; 7],
    }
}

struct Canvas {
    w: usize,
    h: usize,
    rgb: Vec<u8>,
}

impl Canvas {
    fn rect(&mut self, x0: usize, y0: usize, x1: usize, y1: usize, c: [u8; 3]) {
        for y in y0.min(self.h)..y1.min(self.h) {
            for x in x0.min(self.w)..x1.min(self.w) {
                let i = (y * self.w + x) * 3;
                self.rgb[i..i + 3].copy_from_slice(&c);
            }
        }
    }

    /// Text at `(x, y)` (top-left), `scale` pixels per font pixel.
    fn text(&mut self, x: usize, y: usize, s: &str, scale: usize, c: [u8; 3]) {
        for (k, ch) in s.chars().enumerate() {
            let g = glyph(ch);
            let ox = x + k * 6 * scale;
            for (row, bits) in g.iter().enumerate() {
                for col in 0..5 {
                    if bits & (0x10 >> col) != 0 {
                        let px = ox + col * scale;
                        let py = y + row * scale;
                        self.rect(px, py, px + scale, py + scale, c);
                    }
                }
            }
        }
    }
}

/// A number in at most 8 characters (`0.0123`, `1.5E-7`, `123.4`).
pub fn short_number(v: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    let a = v.abs();
    if (1e-3..1e5).contains(&a) {
        let digits = (4 - a.log10().floor() as i32).clamp(0, 4) as usize;
        format!("{v:.digits$}")
    } else {
        format!("{v:.1E}")
    }
}

/// One panel: a title and values.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Title, e.g. `IV CM3`.
    pub title: String,
    /// Values (non-finite ones are skipped).
    pub values: Vec<f64>,
}

/// Draws one histogram per series (20 bins from the minimum to the maximum), three panels per
/// row, each with its title, value range, count and mean.
///
/// # Errors
/// [`Error::Input`] for no series.
pub fn histograms(series: &[Series]) -> Result<Image> {
    if series.is_empty() {
        return Err(Error::Input("nothing to plot".into()));
    }
    let (pw, ph, cols) = (360usize, 220usize, 3usize);
    let rows = series.len().div_ceil(cols);
    let mut c = Canvas {
        w: pw * cols,
        h: ph * rows,
        rgb: vec![255; pw * cols * ph * rows * 3],
    };
    let ink = [40, 40, 40];
    for (k, s) in series.iter().enumerate() {
        let (ox, oy) = ((k % cols) * pw, (k / cols) * ph);
        let v: Vec<f64> = s.values.iter().copied().filter(|x| x.is_finite()).collect();
        c.text(ox + 12, oy + 10, &s.title, 2, ink);
        let (x0, x1, y0, y1) = (ox + 40, ox + pw - 20, oy + 40, oy + ph - 40);
        c.rect(x0, y1, x1, y1 + 2, ink);
        c.rect(x0 - 2, y0, x0, y1 + 2, ink);
        if v.is_empty() {
            c.text(x0 + 10, y0 + 40, "NO VALUES", 2, [150, 150, 150]);
            continue;
        }
        let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let bins = 20usize;
        let mut counts = vec![0usize; bins];
        for &x in &v {
            let b = if hi > lo {
                (((x - lo) / (hi - lo)) * bins as f64) as usize
            } else {
                0
            };
            counts[b.min(bins - 1)] += 1;
        }
        let top = counts.iter().copied().max().unwrap_or(1).max(1);
        let bw = (x1 - x0) / bins;
        for (b, &n) in counts.iter().enumerate() {
            let hgt = (n * (y1 - y0)) / top;
            c.rect(
                x0 + b * bw + 1,
                y1 - hgt,
                x0 + (b + 1) * bw - 1,
                y1,
                [60, 110, 200],
            );
        }
        c.text(x0, y1 + 8, &short_number(lo), 1, ink);
        let hs = short_number(hi);
        c.text(x1.saturating_sub(hs.len() * 6), y1 + 8, &hs, 1, ink);
        c.text(ox + 4, y0, &top.to_string(), 1, ink);
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        c.text(
            x0,
            y1 + 22,
            &format!("N={} MEAN={}", v.len(), short_number(mean)),
            1,
            ink,
        );
    }
    Ok(Image {
        width: c.w,
        height: c.h,
        rgb: c.rgb,
    })
}
