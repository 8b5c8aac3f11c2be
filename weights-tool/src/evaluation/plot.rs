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

/// The column `column` of training logs (`log.csv`: step, lr, loss, ...), as read by
/// [`loss_curves`]: the values in step order.
///
/// # Errors
/// A missing column or a row whose field is not a number, named with the file and line.
pub fn log_column(text: &str, column: &str, file: &str) -> Result<Vec<f64>, String> {
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or("").split(',').collect();
    let at = header
        .iter()
        .position(|h| *h == column)
        .ok_or_else(|| format!("{file}: no column '{column}' (it has {})", header.join(", ")))?;
    lines
        .enumerate()
        .map(|(i, l)| {
            l.split(',')
                .nth(at)
                .and_then(|v| v.parse().ok())
                .ok_or_else(|| format!("{file}:{}: no number in column '{column}'", i + 2))
        })
        .collect()
}

/// Several runs' loss curves in one PNG (the palette in order: blue, red, green, purple, olive),
/// from 0 to `y_max`.
pub fn loss_curves(curves: &[Vec<f64>], y_max: f64) -> Option<Vec<u8>> {
    let colors = [(40, 90, 200), (200, 50, 40), (40, 150, 60), (150, 60, 170), (120, 120, 0)];
    let series: Vec<Series> = curves
        .iter()
        .enumerate()
        .map(|(i, c)| Series { values: c, color: colors[i % colors.len()], reference: false })
        .collect();
    line_plot(&series, 900, 450, y_max)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_log_column_is_read_by_name_and_bad_rows_are_named() {
        let log = "step,lr,loss\n25,1e-3,0.5\n50,1e-3,0.25\n";
        assert_eq!(log_column(log, "loss", "log.csv").unwrap(), [0.5, 0.25]);
        assert!(log_column(log, "diff", "log.csv").unwrap_err().contains("no column 'diff' (it has step, lr, loss)"));
        let e = log_column("step,loss\n25,x\n", "loss", "log.csv").unwrap_err();
        assert!(e.contains("log.csv:2: no number in column 'loss'"), "{e}");
        let png = loss_curves(&[vec![1.0, 0.5], vec![0.9, 0.6]], 2.0).unwrap();
        assert_eq!(&png[1..4], b"PNG");
    }
}
