//! The sign table of `rigs/README.md` ("Which way is positive") is the model's: for each joint
//! listed there, a positive 30-degree twist of its local rotation about x, y and z (the rig's
//! `axis`) is applied to the rest pose, and the way the bone's end moves in the figure's frame
//! (Y up, facing +Z, so +X is the figure's left) must be the table's word.

use std::path::Path;
use tedi_motion::math::{Mat3, Vec3};
use tedi_motion::skeleton::{Motion, Skeleton};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap()
}

/// Where the end of joint `j`'s bone goes under a +30 degree twist about `axis`: its first
/// child's rest offset, or, for a joint without a child or a twist along its bone, a point
/// 10 cm ahead of it (or above it, for a twist about the forward axis).
fn moves(skel: &Skeleton, j: usize, axis: usize) -> &'static str {
    let n = skel.num_joints();
    let child = (0..n).find(|&c| skel.joints[c].parent == Some(j)).map(|c| Vec3::from_array(skel.joints[c].offset));
    let along = |v: Vec3| (v.to_array()[axis].abs() / v.length().max(1e-9)) > 0.9;
    let probe = match child {
        Some(o) if !along(o) => o,
        _ if axis != 2 => Vec3::new(0.0, 0.0, 0.1),
        _ => Vec3::new(0.0, 0.1, 0.0),
    };
    let mut motion = Motion { fps: 30.0, root_pos: vec![Vec3::new(0.0, 1.0, 0.0)], rotations: vec![Mat3::IDENTITY; n] };
    let before = skel.forward_kinematics(&motion, 0);
    let end = |pose: &tedi_motion::skeleton::FramePose| pose.positions[j] + pose.rotations[j].mul_vec(probe);
    motion.rotations[j] = Mat3::axis_rotation(axis, 30f64.to_radians());
    let after = skel.forward_kinematics(&motion, 0);
    let d = (end(&after) - end(&before)).to_array();
    let k = (0..3).max_by(|&a, &b| d[a].abs().total_cmp(&d[b].abs())).unwrap();
    match (k, d[k] > 0.0) {
        (0, true) => "left",
        (0, false) => "right",
        (1, true) => "up",
        (1, false) => "down",
        (2, true) => "forward",
        _ => "back",
    }
}

#[test]
fn the_readmes_sign_table_is_the_models() {
    let b = tedi_weights::bundle::Bundle::load(&root().join("models/default")).unwrap();
    let skel = &b.meta.skeleton;
    let readme = std::fs::read_to_string(root().join("rigs/README.md")).unwrap();
    let table = readme.split("## Which way is positive").nth(1).expect("the section").split("\n## ").next().unwrap();
    let mut rows = 0;
    for line in table.lines().filter(|l| l.starts_with("| `")) {
        let cells: Vec<&str> = line.trim_matches('|').split('|').map(str::trim).collect();
        let name = cells[0].trim_matches('`');
        let j = skel.joints.iter().position(|x| x.name == name).unwrap_or_else(|| panic!("no joint {name}"));
        for axis in 0..3 {
            let got = moves(skel, j, axis);
            let want = cells[1 + axis].split_whitespace().next().unwrap();
            assert_eq!(want, got, "{name} +{}: the table says {want}, the model moves {got}", ["x", "y", "z"][axis]);
        }
        rows += 1;
    }
    assert!(rows >= 10, "{rows} rows");
}

/// The table as the model has it (for writing the README): `cargo test -p tedi-tests --test
/// axis_conventions -- --ignored --nocapture`.
#[test]
#[ignore]
fn print_the_table() {
    let b = tedi_weights::bundle::Bundle::load(&root().join("models/default")).unwrap();
    let skel = &b.meta.skeleton;
    for j in 1..skel.num_joints() {
        println!(
            "| `{}` | {} | {} | {} |",
            skel.joints[j].name,
            moves(skel, j, 0),
            moves(skel, j, 1),
            moves(skel, j, 2)
        );
    }
}
