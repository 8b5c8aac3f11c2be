//! Preview pictures: an animated GIF of the stick figure and a plot of servo angles.

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use tedi_motion::render::{filmstrip, FilmstripOptions, StripRow};
use tedi_motion::skeleton::{Motion, Skeleton};
use tedi_motion::text::{draw_text, text_width};
use tiny_skia::{Color, Paint, PathBuilder, Pixmap, PixmapPaint, Stroke, Transform};

/// The GIF's frame size: tall enough to see the figure.
pub const GIF_WIDTH: u32 = 370;
pub const GIF_HEIGHT: u32 = 480;

/// What the main job's pictures show: the GIF's last seconds and a caption for the filmstrip.
pub struct StreamPictures<'a> {
    pub skel: &'a Skeleton,
    pub gif_motion: &'a Motion,
    pub gif_contacts: Vec<Vec<bool>>,
    /// The run: frames, seconds, seed, schedule, style.
    pub caption: String,
}

/// `stream.png` (a filmstrip across the run: `strip` is its stored motion, its contacts and
/// the seconds between stored frames; a caption line and each panel's time) and `stream.gif`
/// (the last `gif_seconds`) in `stage`.
pub fn write_stream_pictures(
    stage: &Path,
    pics: &StreamPictures,
    strip: (&Motion, Vec<Vec<bool>>, f64),
    gif_seconds: f64,
) -> Result<Vec<PathBuf>> {
    let (strip_motion, strip_contacts, step_s) = strip;
    let png_path = stage.join("stream.png");
    let options = FilmstripOptions { panels: 10, follow: true, ..Default::default() };
    let n = strip_motion.num_frames();
    let row = StripRow { skeleton: pics.skel, motion: strip_motion, contacts: Some(strip_contacts) };
    let strip = filmstrip(&[row], &options)?;
    let times: Vec<String> = (0..options.panels)
        .map(|k| {
            let f = if options.panels == 1 { 0 } else { k * n.saturating_sub(1) / (options.panels - 1) };
            format!("{:.1} S", f as f64 * step_s)
        })
        .collect();
    std::fs::write(&png_path, captioned(&strip, &pics.caption, options.panel_width, &times)?)
        .with_context(|| format!("writing {}", png_path.display()))?;
    let gif_path = stage.join("stream.gif");
    let m = pics.gif_motion;
    let keep = ((gif_seconds * m.fps).ceil() as usize).min(m.num_frames());
    let first = m.num_frames() - keep;
    let last = m.slice(first, m.num_frames());
    let contacts = pics.gif_contacts.get(first..).unwrap_or(&[]).to_vec();
    std::fs::write(&gif_path, gif(pics.skel, &last, Some(contacts), gif_seconds, 10)?)
        .with_context(|| format!("writing {}", gif_path.display()))?;
    Ok(vec![png_path, gif_path])
}

/// The filmstrip with a caption line above it and each panel's time below it.
fn captioned(strip: &Pixmap, caption: &str, panel_width: u32, times: &[String]) -> Result<Vec<u8>> {
    let (top, bottom) = (24u32, 20u32);
    let mut pix = Pixmap::new(strip.width(), strip.height() + top + bottom).context("allocating the filmstrip")?;
    pix.fill(Color::WHITE);
    pix.draw_pixmap(0, top as i32, strip.as_ref(), &PixmapPaint::default(), Transform::identity(), None);
    let ink = Color::from_rgba8(40, 40, 40, 255);
    draw_text(&mut pix, 8.0, 6.0, caption, 2, ink);
    for (k, t) in times.iter().enumerate() {
        let x = k as f32 * panel_width as f32 + (panel_width as f32 - text_width(t, 2) as f32) / 2.0;
        draw_text(&mut pix, x, (strip.height() + top + 3) as f32, t, 2, ink);
    }
    pix.encode_png().context("encoding the filmstrip")
}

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
    let opts = FilmstripOptions {
        panels,
        panel_width: GIF_WIDTH,
        panel_height: GIF_HEIGHT,
        follow: true,
        ..Default::default()
    };
    let strip = filmstrip(&[StripRow { skeleton: skel, motion: &part, contacts: c }], &opts)?;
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

/// One lane per servo, labelled with its name and its soft limits (degrees): commanded (dark)
/// and reached (orange) angle over time, the limits as grey lines, the ticks where the
/// commanded angle sits on a limit (the stream clamped there) marked red; a time axis in
/// seconds (`tick_s` a tick) and a legend.
pub fn servo_plot(names: &[&str], limits: &[(f64, f64)], log: &[(Vec<f64>, Vec<f64>)], tick_s: f64) -> Result<Vec<u8>> {
    let (label_w, plot_w, lane_h, top, bottom) = (220u32, 900u32, 90u32, 26u32, 26u32);
    let lanes = names.len().max(1) as u32;
    let (w, h) = (label_w + plot_w + 10, top + lane_h * lanes + bottom);
    let mut pix = Pixmap::new(w, h).context("allocating the plot")?;
    pix.fill(Color::WHITE);
    let ink = Color::from_rgba8(40, 40, 40, 255);
    let (dark, orange, grey, red) = (
        Color::from_rgba8(30, 30, 30, 255),
        Color::from_rgba8(230, 120, 20, 255),
        Color::from_rgba8(190, 190, 190, 255),
        Color::from_rgba8(220, 30, 30, 255),
    );
    // The legend: each word in its line's colour.
    let mut x = 8.0;
    for (text, c) in [
        ("SERVO ANGLES (DEG): ", ink),
        ("COMMANDED", dark),
        (", ", ink),
        ("REACHED", orange),
        (", ", ink),
        ("LIMITS", grey),
        (", ", ink),
        ("ON A LIMIT", red),
    ] {
        draw_text(&mut pix, x, 6.0, text, 2, c);
        x += text_width(text, 2) as f32;
    }
    let n = log.len().max(2);
    let x_of = |t: usize| label_w as f32 + plot_w as f32 * t as f32 / (n - 1) as f32;
    let line = |pix: &mut Pixmap, pts: &mut dyn Iterator<Item = (f32, f32)>, color: Color, width: f32| {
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
    for (s, name) in names.iter().enumerate() {
        let (lo, hi) = limits.get(s).copied().unwrap_or((-90.0, 90.0));
        let y0 = (top + s as u32 * lane_h) as f32;
        let y_of = |v: f64| y0 + 5.0 + (lane_h as f32 - 10.0) * (1.0 - ((v - lo) / (hi - lo).max(1e-9)) as f32);
        draw_text(&mut pix, 6.0, y0 + lane_h as f32 / 2.0 - 7.0, name, 2, ink);
        draw_text(&mut pix, label_w as f32 - 30.0, y0 + 6.0, &format!("{hi:.0}"), 1, ink);
        draw_text(&mut pix, label_w as f32 - 30.0, y0 + lane_h as f32 - 12.0, &format!("{lo:.0}"), 1, ink);
        line(&mut pix, &mut [(x_of(0), y_of(lo)), (x_of(n - 1), y_of(lo))].into_iter(), grey, 1.0);
        line(&mut pix, &mut [(x_of(0), y_of(hi)), (x_of(n - 1), y_of(hi))].into_iter(), grey, 1.0);
        let every = (log.len() / 3000).max(1);
        line(&mut pix, &mut log.iter().enumerate().step_by(every).map(|(t, (c, _))| (x_of(t), y_of(c[s]))), dark, 1.2);
        line(
            &mut pix,
            &mut log.iter().enumerate().step_by(every).map(|(t, (_, r))| (x_of(t), y_of(r[s]))),
            orange,
            1.0,
        );
        let mut paint = Paint::default();
        paint.set_color(red);
        for (t, (c, _)) in log.iter().enumerate() {
            let v = c[s];
            if (v - lo).abs() < 1e-6 || (v - hi).abs() < 1e-6 {
                if let Some(r) = tiny_skia::Rect::from_xywh(x_of(t) - 1.5, y_of(v) - 1.5, 3.0, 3.0) {
                    pix.fill_rect(r, &paint, Transform::identity(), None);
                }
            }
        }
    }
    // The time axis: a label about every tenth of the run.
    let secs = log.len() as f64 * tick_s;
    let step = [0.5, 1.0, 2.0, 5.0, 10.0, 20.0, 30.0, 60.0].into_iter().find(|&st| secs / st <= 12.0).unwrap_or(120.0);
    let y = (top + lane_h * lanes + 6) as f32;
    let mut t = 0.0;
    while t <= secs + 1e-9 {
        let x = label_w as f32 + plot_w as f32 * (t / secs.max(1e-9)) as f32;
        draw_text(&mut pix, x - 8.0, y, &format!("{t:.1}"), 1, ink);
        t += step;
    }
    draw_text(&mut pix, 6.0, y, "TIME (S)", 1, ink);
    pix.encode_png().context("encoding the plot")
}

/// Joints of the axis picture: the spine, the head, the arms and the legs.
pub const AXIS_JOINTS: [&str; 10] =
    ["abdomen", "neck", "head", "lShldr", "lForeArm", "rShldr", "rForeArm", "lThigh", "lShin", "rThigh"];

/// Which way is positive, as a picture: a row per joint of [`AXIS_JOINTS`], the rest pose and
/// then the joint twisted +45 degrees about its x, y and z axis, each panel labelled; the
/// camera looks at the figure's front from its left (the figure faces +Z; +X is its left).
pub fn axes_png(skel: &Skeleton) -> Result<Vec<u8>> {
    let n = skel.num_joints();
    let mut motions = Vec::new();
    let mut labels = Vec::new();
    for name in AXIS_JOINTS {
        let Some(j) = skel.joints.iter().position(|x| x.name == name) else { continue };
        let mut m = Motion { fps: 30.0, root_pos: Vec::new(), rotations: Vec::new() };
        for axis in [None, Some(0), Some(1), Some(2)] {
            m.root_pos.push(tedi_motion::math::Vec3::new(0.0, 0.95, 0.0));
            for k in 0..n {
                let r = match axis {
                    Some(a) if k == j => tedi_motion::math::Mat3::axis_rotation(a, 45f64.to_radians()),
                    _ => tedi_motion::math::Mat3::IDENTITY,
                };
                m.rotations.push(r);
            }
            labels.push(match axis {
                None => format!("{name}: REST"),
                Some(a) => format!("{name} +{}", ["X", "Y", "Z"][a]),
            });
        }
        motions.push(m);
    }
    let rows: Vec<StripRow> = motions.iter().map(|m| StripRow { skeleton: skel, motion: m, contacts: None }).collect();
    let opts =
        FilmstripOptions { panels: 4, panel_width: 200, panel_height: 220, azimuth_deg: 35.0, ..Default::default() };
    let mut pix = filmstrip(&rows, &opts)?;
    let ink = Color::from_rgba8(40, 40, 40, 255);
    let row_h = opts.panel_height;
    for (i, label) in labels.iter().enumerate() {
        let (r, c) = (i / 4, i % 4);
        draw_text(&mut pix, (c as u32 * opts.panel_width + 6) as f32, (r as u32 * row_h + 6) as f32, label, 2, ink);
    }
    pix.encode_png().context("encoding the axis picture")
}

/// Frames of the whole run the filmstrip keeps to choose its panels from: every k-th frame,
/// k doubling whenever the store is full, so ten panels span the run at any length.
const STRIP_STORE: usize = 2048;

/// Every k-th frame of a run of any length (k doubling as the store fills) and their contact
/// flags, for a filmstrip whose panels span the whole run.
pub(crate) struct Decimated {
    pub(crate) step: usize,
    seen: usize,
    pub(crate) motion: Motion,
    pub(crate) contacts: Vec<Vec<bool>>,
}

impl Decimated {
    pub(crate) fn new(fps: f64) -> Decimated {
        Decimated {
            step: 1,
            seen: 0,
            motion: Motion { fps, root_pos: Vec::new(), rotations: Vec::new() },
            contacts: Vec::new(),
        }
    }

    pub(crate) fn push(&mut self, frame: &Motion, planted: &[bool]) {
        if self.seen % self.step == 0 {
            append_frame(&mut self.motion, frame);
            self.contacts.push(planted.to_vec());
            let n = self.motion.num_frames();
            if n >= STRIP_STORE {
                // Keep every other frame and take every 2k-th from now on; compacted in place,
                // so the store keeps its allocation and the process its resident size.
                let j = self.motion.num_joints();
                for (dst, src) in (0..n).step_by(2).enumerate() {
                    self.motion.root_pos[dst] = self.motion.root_pos[src];
                    self.motion.rotations.copy_within(src * j..(src + 1) * j, dst * j);
                    self.contacts.swap(dst, src);
                }
                let half = n.div_ceil(2);
                self.motion.root_pos.truncate(half);
                self.motion.rotations.truncate(half * j);
                self.contacts.truncate(half);
                self.step *= 2;
            }
        }
        self.seen += 1;
    }
}

/// Appends the one frame of `frame` to `to`.
pub(crate) fn append_frame(to: &mut Motion, frame: &Motion) {
    to.root_pos.extend_from_slice(&frame.root_pos);
    to.rotations.extend_from_slice(&frame.rotations);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn red_pixels(png: &[u8]) -> usize {
        let p = Pixmap::decode_png(png).unwrap();
        p.pixels().iter().filter(|c| c.red() > 200 && c.green() < 60 && c.blue() < 60).count()
    }

    #[test]
    fn the_axis_picture_has_a_row_per_joint_and_four_panels() {
        let blob = crate::model::BlobBytes::Bundled;
        let skel = crate::model::skeleton(&blob.parse().unwrap()).unwrap();
        let p = Pixmap::decode_png(&axes_png(&skel).unwrap()).unwrap();
        assert_eq!((p.width(), p.height()), (4 * 200, AXIS_JOINTS.len() as u32 * 220));
        // The committed picture has the same layout.
        let committed =
            Pixmap::decode_png(&std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/../rigs/axes.png")).unwrap())
                .unwrap();
        assert_eq!((committed.width(), committed.height()), (p.width(), p.height()));
    }

    #[test]
    fn the_servo_plot_has_a_lane_per_servo_and_marks_the_ticks_on_a_limit() {
        let log: Vec<(Vec<f64>, Vec<f64>)> =
            (0..200).map(|t| (vec![t as f64 * 0.1, 0.0], vec![t as f64 * 0.1, 0.0])).collect();
        let names = ["head_pan", "head_tilt"];
        // No tick on a limit: only the legend's red word.
        let calm = servo_plot(&names, &[(-30.0, 30.0), (-30.0, 30.0)], &log, 0.02).unwrap();
        let p = Pixmap::decode_png(&calm).unwrap();
        assert_eq!((p.width(), p.height()), (220 + 900 + 10, 26 + 2 * 90 + 26));
        let legend = red_pixels(&calm);
        // Servo 0 reaches its upper limit (10 degrees) from tick 100 on: marked.
        let hitting: Vec<_> = log.iter().map(|(c, r)| (vec![c[0].min(10.0), c[1]], r.clone())).collect();
        let marked = servo_plot(&names, &[(-30.0, 10.0), (-30.0, 30.0)], &hitting, 0.02).unwrap();
        assert!(red_pixels(&marked) > legend + 100, "{} red pixels against the legend's {legend}", red_pixels(&marked));
    }

    #[test]
    fn the_filmstrip_store_spans_a_run_of_any_length_in_bounded_memory() {
        let frame = |f: usize| Motion {
            fps: 30.0,
            root_pos: vec![tedi_motion::math::Vec3::new(f as f64, 0.0, 0.0)],
            rotations: vec![tedi_motion::math::Mat3::IDENTITY; 2],
        };
        let mut d = Decimated::new(30.0);
        for f in 0..100_000 {
            d.push(&frame(f), &[f % 2 == 0]);
            assert!(d.motion.num_frames() < STRIP_STORE);
        }
        assert_eq!(d.motion.rotations.len(), 2 * d.motion.num_frames());
        assert_eq!(d.contacts.len(), d.motion.num_frames());
        assert!(d.step.is_power_of_two() && d.step >= 64, "step {}", d.step);
        // Every kept frame is a multiple of the step, in order, from the first to near the end.
        let kept: Vec<usize> = d.motion.root_pos.iter().map(|p| p.x as usize).collect();
        assert_eq!(kept[0], 0);
        assert!(kept.windows(2).all(|w| w[1] - w[0] == d.step));
        assert!(*kept.last().unwrap() >= 100_000 - d.step);
        assert!(d.contacts.iter().zip(&kept).all(|(c, &f)| c[0] == (f % 2 == 0)));
    }
}
