//! Stick-figure filmstrips to PNG: a row of panels per motion, equally spaced frames, one fixed
//! camera for every panel (so travel shows against the ground grid), feet drawn filled while
//! their contact label is set.

use crate::math::Vec3;
use crate::skeleton::{Motion, Profile, Skeleton};
use tiny_skia::{Color, FillRule, Paint, PathBuilder, Pixmap, Stroke, Transform};

#[derive(Clone, Debug)]
pub struct FilmstripOptions {
    pub panels: usize,
    pub panel_width: u32,
    pub panel_height: u32,
    /// Camera azimuth about +y and elevation, degrees.
    pub azimuth_deg: f64,
    pub elevation_deg: f64,
    /// Centre every panel on the root (the grid slides underneath, showing travel) instead of
    /// one fixed view of the whole motion; for long motions that travel far.
    pub follow: bool,
}

impl Default for FilmstripOptions {
    fn default() -> Self {
        FilmstripOptions {
            panels: 8,
            panel_width: 220,
            panel_height: 300,
            azimuth_deg: 30.0,
            elevation_deg: 15.0,
            follow: false,
        }
    }
}

/// One row of the filmstrip.
pub struct StripRow<'a> {
    pub skeleton: &'a Skeleton,
    pub motion: &'a Motion,
    /// Per frame, per contact point: planted or not (optional).
    pub contacts: Option<Vec<Vec<bool>>>,
}

#[derive(Debug)]
pub struct RenderError(pub String);

impl std::fmt::Display for RenderError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "render: {}", self.0)
    }
}
impl std::error::Error for RenderError {}

struct Camera {
    az: f64,
    el: f64,
}

impl Camera {
    /// World -> (right, up) on the image plane (orthographic).
    fn project(&self, p: Vec3) -> (f64, f64) {
        let (sa, ca) = self.az.sin_cos();
        let x = ca * p.x - sa * p.z;
        let z = sa * p.x + ca * p.z;
        let (se, ce) = self.el.sin_cos();
        let y = ce * p.y - se * z;
        (x, y)
    }
}

fn side_color(profile: Option<&Profile>, name: &str) -> Color {
    let side = profile.map_or(0, |p| p.naming.side(name));
    match side {
        1 => Color::from_rgba8(40, 90, 200, 255),
        -1 => Color::from_rgba8(200, 50, 40, 255),
        _ => Color::from_rgba8(30, 30, 30, 255),
    }
}

/// Renders the rows to PNG bytes. Every row must have at least one frame.
pub fn filmstrip_png(rows: &[StripRow], opts: &FilmstripOptions) -> Result<Vec<u8>, RenderError> {
    filmstrip(rows, opts)?.encode_png().map_err(|e| RenderError(format!("PNG encoding failed: {e}")))
}

/// [`filmstrip_png`]'s picture before encoding, for callers that draw on it.
///
/// # Errors
/// As [`filmstrip_png`].
pub fn filmstrip(rows: &[StripRow], opts: &FilmstripOptions) -> Result<Pixmap, RenderError> {
    if rows.is_empty() || opts.panels == 0 {
        return Err(RenderError("nothing to draw: no rows or zero panels".into()));
    }
    // The image's size follows the panel count: bounded before anything is allocated.
    if opts.panels > 256 || rows.len() > 64 {
        return Err(RenderError(format!(
            "{} panels in {} rows: at most 256 panels and 64 rows",
            opts.panels,
            rows.len()
        )));
    }
    if let Some(r) = rows.iter().find(|r| r.motion.num_frames() == 0) {
        return Err(RenderError(format!("a '{}' motion has no frames", r.skeleton.profile)));
    }
    let cam = Camera { az: opts.azimuth_deg.to_radians(), el: opts.elevation_deg.to_radians() };
    // Frame choice and world bounds over everything drawn, so all panels share one camera.
    let mut lo = (f64::INFINITY, f64::INFINITY);
    let mut hi = (f64::NEG_INFINITY, f64::NEG_INFINITY);
    let mut ground_lo = (f64::INFINITY, f64::INFINITY);
    let mut ground_hi = (f64::NEG_INFINITY, f64::NEG_INFINITY);
    let mut poses = Vec::new();
    for row in rows {
        let n = row.motion.num_frames();
        let mut row_poses = Vec::new();
        for k in 0..opts.panels {
            let f = if opts.panels == 1 { 0 } else { k * (n - 1) / (opts.panels - 1) };
            let pose = row.skeleton.forward_kinematics(row.motion, f);
            let root = row.motion.root_pos[f];
            let off = if opts.follow { Vec3::new(root.x, 0.0, root.z) } else { Vec3::ZERO };
            for p in pose.positions.iter().chain(row.skeleton.end_site_positions(&pose).iter().map(|(_, p)| p)) {
                let p = *p - off;
                let (x, y) = cam.project(p);
                lo = (lo.0.min(x), lo.1.min(y));
                hi = (hi.0.max(x), hi.1.max(y));
                ground_lo = (ground_lo.0.min(p.x), ground_lo.1.min(p.z));
                ground_hi = (ground_hi.0.max(p.x), ground_hi.1.max(p.z));
            }
            row_poses.push((f, pose, off));
        }
        poses.push(row_poses);
    }
    // The ground grid (0.5 m cells) under everything drawn, included in the view.
    let snap = |v: f64, up: bool| {
        if up {
            (v * 2.0).ceil() / 2.0
        } else {
            (v * 2.0).floor() / 2.0
        }
    };
    let (gx0, gx1) = (snap(ground_lo.0 - 0.25, false), snap(ground_hi.0 + 0.25, true));
    let (gz0, gz1) = (snap(ground_lo.1 - 0.25, false), snap(ground_hi.1 + 0.25, true));
    for gx in [gx0, gx1] {
        for gz in [gz0, gz1] {
            let (x, y) = cam.project(Vec3::new(gx, 0.0, gz));
            lo = (lo.0.min(x), lo.1.min(y));
            hi = (hi.0.max(x), hi.1.max(y));
        }
    }
    let (pw, ph) = (opts.panel_width as f64, opts.panel_height as f64);
    let margin = 10.0;
    let scale = ((pw - 2.0 * margin) / (hi.0 - lo.0).max(1e-6)).min((ph - 2.0 * margin) / (hi.1 - lo.1).max(1e-6));
    let width = opts.panel_width * opts.panels as u32;
    let height = opts.panel_height * rows.len() as u32;
    let mut pix =
        Pixmap::new(width, height).ok_or_else(|| RenderError(format!("cannot allocate a {width}x{height} image")))?;
    pix.fill(Color::WHITE);

    let to_px = |p: Vec3, col: usize, row: usize, off: Vec3| -> (f32, f32) {
        let (x, y) = cam.project(p - off);
        let cx = col as f64 * pw + margin + (x - lo.0) * scale + ((pw - 2.0 * margin) - (hi.0 - lo.0) * scale) / 2.0;
        let cy =
            row as f64 * ph + ph - margin - (y - lo.1) * scale - ((ph - 2.0 * margin) - (hi.1 - lo.1) * scale) / 2.0;
        (cx as f32, cy as f32)
    };
    let line = |pix: &mut Pixmap, a: (f32, f32), b: (f32, f32), color: Color, w: f32| {
        let mut pb = PathBuilder::new();
        pb.move_to(a.0, a.1);
        pb.line_to(b.0, b.1);
        if let Some(path) = pb.finish() {
            let mut paint = Paint::default();
            paint.set_color(color);
            paint.anti_alias = true;
            let stroke = Stroke { width: w, line_cap: tiny_skia::LineCap::Round, ..Stroke::default() };
            pix.stroke_path(&path, &paint, &stroke, Transform::identity(), None);
        }
    };
    let dot = |pix: &mut Pixmap, c: (f32, f32), r: f32, color: Color| {
        if let Some(path) = PathBuilder::from_circle(c.0, c.1, r) {
            let mut paint = Paint::default();
            paint.set_color(color);
            paint.anti_alias = true;
            pix.fill_path(&path, &paint, FillRule::Winding, Transform::identity(), None);
        }
    };

    let grid = Color::from_rgba8(200, 200, 200, 255);
    for (r, row) in rows.iter().enumerate() {
        let profile = Profile::by_name(&row.skeleton.profile);
        for (col, (frame, pose, off)) in poses[r].iter().enumerate() {
            let off = *off;
            // Separator and ground grid (0.5 m cells).
            line(
                &mut pix,
                ((col as f64 * pw) as f32, (r as f64 * ph) as f32),
                ((col as f64 * pw) as f32, ((r + 1) as f64 * ph) as f32),
                grid,
                1.0,
            );
            // Grid lines on world multiples of 0.5 m, inside this panel's view of the floor.
            let (gx0, gx1, gz0, gz1) = (off.x + gx0, off.x + gx1, off.z + gz0, off.z + gz1);
            let mut x = snap(gx0 - 1e-9, true);
            while x <= gx1 + 1e-9 {
                line(
                    &mut pix,
                    to_px(Vec3::new(x, 0.0, gz0), col, r, off),
                    to_px(Vec3::new(x, 0.0, gz1), col, r, off),
                    grid,
                    1.0,
                );
                x += 0.5;
            }
            let mut z = snap(gz0 - 1e-9, true);
            while z <= gz1 + 1e-9 {
                line(
                    &mut pix,
                    to_px(Vec3::new(gx0, 0.0, z), col, r, off),
                    to_px(Vec3::new(gx1, 0.0, z), col, r, off),
                    grid,
                    1.0,
                );
                z += 0.5;
            }
            // Root path so far, on the ground.
            let trail = Color::from_rgba8(120, 180, 120, 255);
            let step = (frame / 60).max(1);
            let (x0, x1) = ((col as f64 * pw) as f32, ((col + 1) as f64 * pw) as f32);
            let (y0, y1) = ((r as f64 * ph) as f32, ((r + 1) as f64 * ph) as f32);
            let inside = |q: (f32, f32)| q.0 >= x0 && q.0 <= x1 && q.1 >= y0 && q.1 <= y1;
            let mut prev: Option<(f32, f32)> = None;
            for f in (0..=*frame).step_by(step) {
                let p = row.motion.root_pos[f];
                let q = to_px(Vec3::new(p.x, 0.0, p.z), col, r, off);
                // Segments leaving the panel are dropped (a following camera sees little of the path).
                if let Some(a) = prev.filter(|a| inside(*a) && inside(q)) {
                    line(&mut pix, a, q, trail, 1.5);
                }
                prev = Some(q);
            }
            // Bones, end sites, joints.
            for (j, joint) in row.skeleton.joints.iter().enumerate() {
                let color = side_color(profile, &joint.name);
                if let Some(p) = joint.parent {
                    line(
                        &mut pix,
                        to_px(pose.positions[p], col, r, off),
                        to_px(pose.positions[j], col, r, off),
                        color,
                        3.0,
                    );
                }
            }
            for (j, p) in row.skeleton.end_site_positions(pose) {
                let color = side_color(profile, &row.skeleton.joints[j].name);
                line(&mut pix, to_px(pose.positions[j], col, r, off), to_px(p, col, r, off), color, 2.0);
            }
            let head = pose.positions.iter().map(|p| to_px(*p, col, r, off));
            for p in head {
                dot(&mut pix, p, 2.0, Color::from_rgba8(30, 30, 30, 255));
            }
            if let Some(contacts) = &row.contacts {
                if let Some(flags) = contacts.get(*frame) {
                    for (k, c) in row.skeleton.contact_positions(pose).iter().enumerate() {
                        if flags.get(k).copied().unwrap_or(false) {
                            dot(&mut pix, to_px(*c, col, r, off), 4.5, Color::from_rgba8(250, 160, 0, 255));
                        }
                    }
                }
            }
        }
    }
    Ok(pix)
}
