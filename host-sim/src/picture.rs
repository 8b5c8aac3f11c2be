//! Preview pictures: an animated GIF of the stick figure and a plot of servo angles.

use anyhow::{Context, Result};
use tedi_motion::render::{filmstrip_png, FilmstripOptions, StripRow};
use tedi_motion::skeleton::{Motion, Skeleton};
use tiny_skia::{Color, Paint, PathBuilder, Pixmap, Stroke, Transform};

/// The first `seconds` of the motion at `gif_fps`, one shared camera following the root.
pub fn gif(
    skel: &Skeleton,
    motion: &Motion,
    contacts: Option<Vec<Vec<bool>>>,
    seconds: f64,
    gif_fps: u32,
) -> Result<Vec<u8>> {
    let n = motion.num_frames().min((seconds * motion.fps) as usize).max(1);
    let step = (motion.fps / gif_fps as f64).round().max(1.0) as usize;
    let panels = n.div_ceil(step).max(1);
    // The filmstrip renders equally spaced frames with one camera; frames k * (n-1)/(panels-1)
    // are the GIF's frames when the slice length is (panels - 1) * step + 1.
    let len = ((panels - 1) * step + 1).min(motion.num_frames());
    let part = motion.slice(0, len);
    let c = contacts.map(|c| c[..len.min(c.len())].to_vec());
    let opts = FilmstripOptions { panels, panel_width: 200, panel_height: 260, follow: true, ..Default::default() };
    let png = filmstrip_png(&[StripRow { skeleton: skel, motion: &part, contacts: c }], &opts)?;
    let strip = Pixmap::decode_png(&png).context("decoding the rendered strip")?;
    let (w, h) = (opts.panel_width, opts.panel_height);
    let mut out = Vec::new();
    {
        let mut enc = gif::Encoder::new(&mut out, w as u16, h as u16, &[]).context("GIF encoder")?;
        enc.set_repeat(gif::Repeat::Infinite).context("GIF repeat")?;
        for k in 0..panels as u32 {
            let mut rgba = Vec::with_capacity((w * h * 4) as usize);
            for y in 0..h {
                let row = (y * strip.width() + k * w) as usize * 4;
                rgba.extend_from_slice(&strip.data()[row..row + w as usize * 4]);
            }
            let mut frame = gif::Frame::from_rgba_speed(w as u16, h as u16, &mut rgba, 30);
            frame.delay = (100 / gif_fps).max(1) as u16;
            enc.write_frame(&frame).context("GIF frame")?;
        }
    }
    Ok(out)
}

/// One panel per servo: commanded (dark) and reached (orange) angle over time; the soft
/// limits as grey lines.
pub fn servo_plot(names: usize, limits: &[(f64, f64)], log: &[(Vec<f64>, Vec<f64>)]) -> Result<Vec<u8>> {
    let (pw, ph) = (900u32, 90u32);
    let mut pix = Pixmap::new(pw, ph * names.max(1) as u32).context("allocating the plot")?;
    pix.fill(Color::WHITE);
    let n = log.len().max(2);
    for s in 0..names {
        let (lo, hi) = limits.get(s).copied().unwrap_or((-90.0, 90.0));
        let y0 = (s as u32 * ph) as f32;
        let to_px = |t: usize, v: f64| -> (f32, f32) {
            let x = 5.0 + (pw as f32 - 10.0) * t as f32 / (n - 1) as f32;
            let y = y0 + 5.0 + (ph as f32 - 10.0) * (1.0 - ((v - lo) / (hi - lo).max(1e-9)) as f32);
            (x, y)
        };
        let mut line = |pts: &mut dyn Iterator<Item = (f32, f32)>, color: Color, width: f32| {
            let mut pb = PathBuilder::new();
            if let Some(p) = pts.next() {
                pb.move_to(p.0, p.1);
            }
            for p in pts {
                pb.line_to(p.0, p.1);
            }
            if let Some(path) = pb.finish() {
                let mut paint = Paint::default();
                paint.set_color(color);
                paint.anti_alias = true;
                pix.stroke_path(&path, &paint, &Stroke { width, ..Default::default() }, Transform::identity(), None);
            }
        };
        let grey = Color::from_rgba8(190, 190, 190, 255);
        line(&mut [to_px(0, lo), to_px(n - 1, lo)].into_iter(), grey, 1.0);
        line(&mut [to_px(0, hi), to_px(n - 1, hi)].into_iter(), grey, 1.0);
        let every = (log.len() / 3000).max(1);
        line(
            &mut log.iter().enumerate().step_by(every).map(|(t, (c, _))| to_px(t, c[s])),
            Color::from_rgba8(30, 30, 30, 255),
            1.2,
        );
        line(
            &mut log.iter().enumerate().step_by(every).map(|(t, (_, r))| to_px(t, r[s])),
            Color::from_rgba8(230, 120, 20, 255),
            1.0,
        );
    }
    pix.encode_png().context("encoding the plot")
}
