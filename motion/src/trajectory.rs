//! Root trajectories for trajectory control: a path of world (x, z) points, one per 30 fps
//! frame, turned into the root channels of the motion representation.

/// Root-channel targets (raw units: rad/frame, m/frame) for a world path of (x, z) points, one
/// per 30 fps frame: the figure faces along the path, so the heading is the direction of travel
/// (held through stops), the displacement is the step in that heading's frame.
pub fn trajectory_root_channels(path: &[(f64, f64)]) -> Vec<[f64; 3]> {
    let mut out = Vec::with_capacity(path.len());
    let mut heading: Option<f64> = None;
    for t in 0..path.len() {
        let (dx, dz) = if t == 0 { (0.0, 0.0) } else { (path[t].0 - path[t - 1].0, path[t].1 - path[t - 1].1) };
        let prev = heading.unwrap_or(0.0);
        let h = if dx.hypot(dz) > 1e-4 { dx.atan2(dz) } else { prev };
        let w = if heading.is_some() { crate::math::wrap_angle(h - prev) } else { 0.0 };
        heading = Some(h);
        let (s, c) = h.sin_cos();
        // Ry(-h) (dx, dz): x' = c dx - s dz, z' = s dx + c dz.
        out.push([w, c * dx - s * dz, s * dx + c * dz]);
    }
    out
}

/// The farthest a trajectory may move between two 30 fps frames, in metres (15 m/s, faster
/// than a sprinter; the dance data move under 0.1 m per frame).
pub const MAX_STEP_M: f64 = 0.5;

/// The largest |x| or |z| of a trajectory point, in metres.
pub const MAX_COORD_M: f64 = 10_000.0;

/// Reads a trajectory CSV: one `x,z` line (metres) per 30 fps frame; blank lines and lines
/// starting with `#` are skipped. Points beyond [`MAX_COORD_M`] and steps longer than
/// [`MAX_STEP_M`] are refused with their line: a figure cannot follow them.
pub fn read_trajectory_csv(text: &str) -> Result<Vec<(f64, f64)>, String> {
    let mut out: Vec<(f64, f64)> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let l = line.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let mut it = l.split(',').map(str::trim);
        let parse = |v: Option<&str>, what: &str| -> Result<f64, String> {
            let v = v.ok_or_else(|| format!("trajectory line {}: expected 'x,z', missing {what}", i + 1))?;
            v.parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| format!("trajectory line {}: {what} '{v}' is not a finite number", i + 1))
        };
        let x = parse(it.next(), "x")?;
        let z = parse(it.next(), "z")?;
        if it.next().is_some() {
            return Err(format!("trajectory line {}: expected 2 values 'x,z'", i + 1));
        }
        if x.abs() > MAX_COORD_M || z.abs() > MAX_COORD_M {
            return Err(format!("trajectory line {}: ({x}, {z}) is beyond {MAX_COORD_M} m from the origin", i + 1));
        }
        if let Some(&(px, pz)) = out.last() {
            let step: f64 = (x - px).hypot(z - pz);
            if step > MAX_STEP_M {
                return Err(format!(
                    "trajectory line {}: a step of {step:.2} m from the previous point; at most {MAX_STEP_M} m per 30 fps frame ({} m/s)",
                    i + 1,
                    MAX_STEP_M * 30.0
                ));
            }
        }
        out.push((x, z));
    }
    if out.len() < 2 {
        return Err(format!("a trajectory needs at least 2 points, found {}", out.len()));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn infeasible_trajectories_are_refused_with_their_line() {
        assert!(read_trajectory_csv("0,0\n0,0.4\n0.3,0.6\n").is_ok());
        let e = read_trajectory_csv("0,0\n0,0.1\n5,0.1\n").unwrap_err();
        assert!(e.starts_with("trajectory line 3: a step of 5.00 m"), "{e}");
        let e = read_trajectory_csv("# path\n0,0\n1e30,0\n").unwrap_err();
        assert!(e.starts_with("trajectory line 3:") && e.contains("beyond"), "{e}");
    }

    #[test]
    fn trajectory_channels_integrate_back_to_the_path() {
        let path: Vec<(f64, f64)> = (0..100).map(|t| ((t as f64 * 0.05).sin(), t as f64 * 0.02)).collect();
        let ch = trajectory_root_channels(&path);
        // Integrate as the decoder does: theta += w, p += Ry(theta) d, from the first heading.
        let first = (path[1].0 - path[0].0).atan2(path[1].1 - path[0].1);
        let (mut th, mut x, mut z) = (first, path[0].0, path[0].1);
        for (t, c) in ch.iter().enumerate().skip(1) {
            if t > 1 {
                th += c[0];
            }
            x += th.cos() * c[1] + th.sin() * c[2];
            z += -th.sin() * c[1] + th.cos() * c[2];
            assert!((x - path[t].0).abs() < 1e-9 && (z - path[t].1).abs() < 1e-9, "frame {t}");
        }
        // Walking forward: all displacement along the heading.
        assert!(ch.iter().skip(1).all(|c| c[1].abs() < 1e-9 && c[2] > 0.0));
    }

    #[test]
    fn bad_trajectory_files_name_the_line() {
        let e = read_trajectory_csv("0,0\n1,abc\n").unwrap_err();
        assert!(e.contains("line 2") && e.contains("abc"), "{e}");
        let e = read_trajectory_csv("0,0\n1,NaN\n").unwrap_err();
        assert!(e.contains("finite"), "{e}");
        assert!(read_trajectory_csv("# header\n0,0\n").is_err(), "one point is not a path");
        assert!(read_trajectory_csv("0,0,0\n1,1\n").unwrap_err().contains("2 values"));
        assert_eq!(read_trajectory_csv("# x,z\n0,0\n\n0.1,0.2\n").unwrap(), vec![(0.0, 0.0), (0.1, 0.2)]);
    }
}
