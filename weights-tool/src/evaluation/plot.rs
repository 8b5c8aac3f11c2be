//! Minimal line plots to PNG (no text: captions and axis ranges go in the report beside them).

use tiny_skia::{Color, Paint, PathBuilder, Pixmap, Stroke, Transform};

pub struct Series<'a> {
    pub values: &'a [f64],
    pub color: (u8, u8, u8),
    /// Draw as a dashed horizontal reference (uses the mean of `values`).
    pub reference: bool,
}

/// Plots the series over a shared x range (index) and y range `[0, y_max]`, with light grid
/// lines at every quarter of each axis.
pub fn line_plot(series: &[Series], width: u32, height: u32, y_max: f64) -> Option<Vec<u8>> {
    let mut pix = Pixmap::new(width, height)?;
    pix.fill(Color::WHITE);
    let (w, h) = (width as f32, height as f32);
    let m = 20.0f32;
    let stroke_line = |pix: &mut Pixmap, pts: &[(f32, f32)], color: Color, width: f32, dash: bool| {
        let mut pb = PathBuilder::new();
        for (i, p) in pts.iter().enumerate() {
            if i == 0 {
                pb.move_to(p.0, p.1);
            } else {
                pb.line_to(p.0, p.1);
            }
        }
        if let Some(path) = pb.finish() {
            let mut paint = Paint::default();
            paint.set_color(color);
            paint.anti_alias = true;
            let mut stroke = Stroke { width, ..Stroke::default() };
            if dash {
                stroke.dash = tiny_skia::StrokeDash::new(vec![8.0, 6.0], 0.0);
            }
            pix.stroke_path(&path, &paint, &stroke, Transform::identity(), None);
        }
    };
    let grid = Color::from_rgba8(225, 225, 225, 255);
    for i in 0..=4 {
        let x = m + (w - 2.0 * m) * i as f32 / 4.0;
        let y = m + (h - 2.0 * m) * i as f32 / 4.0;
        stroke_line(&mut pix, &[(x, m), (x, h - m)], grid, 1.0, false);
        stroke_line(&mut pix, &[(m, y), (w - m, y)], grid, 1.0, false);
    }
    let n = series.iter().filter(|s| !s.reference).map(|s| s.values.len()).max().unwrap_or(1).max(2);
    let ymax = y_max.max(1e-12);
    let to_px = |i: usize, v: f64| {
        (m + (w - 2.0 * m) * i as f32 / (n - 1) as f32, h - m - (h - 2.0 * m) * (v / ymax).clamp(0.0, 1.0) as f32)
    };
    for s in series {
        let color = Color::from_rgba8(s.color.0, s.color.1, s.color.2, 255);
        if s.reference {
            let mean = s.values.iter().sum::<f64>() / s.values.len().max(1) as f64;
            stroke_line(&mut pix, &[to_px(0, mean), to_px(n - 1, mean)], color, 2.0, true);
        } else {
            let pts: Vec<(f32, f32)> = s.values.iter().enumerate().map(|(i, v)| to_px(i, *v)).collect();
            stroke_line(&mut pix, &pts, color, 1.5, false);
        }
    }
    let axis = Color::from_rgba8(60, 60, 60, 255);
    stroke_line(&mut pix, &[(m, m), (m, h - m), (w - m, h - m)], axis, 1.5, false);
    pix.encode_png().ok()
}
