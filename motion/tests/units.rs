//! Every kind of BVH file the tools read is loaded at its true scale: the CMU sets in
//! centimetres, and the project's own files (written on the model skeleton, in metres: the
//! primers, `Skeleton::to_bvh` output such as `stream.bvh`, rollouts and decoded clips, and the
//! streaming writer's) in metres, so `render` draws a figure, not a dot, and `roundtrip`
//! measures in metres.

use std::path::{Path, PathBuf};
use tedi_motion::skeleton::{Motion, Skeleton};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Standing height proxy: root to the first contact joint (a heel) in the rest pose, metres.
fn leg_m(skel: &Skeleton) -> f64 {
    let mut j = skel.contacts[0].joint;
    let mut leg = 0.0;
    while let Some(p) = skel.joints[j].parent {
        let o = skel.joints[j].offset;
        leg += (o[0] * o[0] + o[1] * o[1] + o[2] * o[2]).sqrt();
        j = p;
    }
    leg
}

/// Largest joint-position difference (metres) between two motions on the same joints.
fn worst_gap(a: (&Skeleton, &Motion), b: (&Skeleton, &Motion)) -> f64 {
    let frames = a.1.num_frames().min(b.1.num_frames());
    let mut worst: f64 = 0.0;
    for f in 0..frames {
        let (pa, pb) = (a.0.forward_kinematics(a.1, f), b.0.forward_kinematics(b.1, f));
        for (x, y) in pa.positions.iter().zip(&pb.positions) {
            worst = worst.max((*x - *y).length());
        }
    }
    worst
}

fn load(path: &Path) -> tedi_motion::Clip {
    tedi_motion::load_clip(path).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn centimetre_mocap_and_the_projects_metre_files_load_at_the_same_scale() {
    let cmu = load(&repo().join("data/fixtures/cmu/cmu-dance_salsa_01_first480.bvh"));
    let leg = leg_m(&cmu.skeleton);
    assert!((0.6..1.2).contains(&leg), "CMU dance leg {leg} m");

    // The primers the default model ships (written in metres on the model skeleton).
    let primers = std::fs::read_dir(repo().join("models/default/primers")).unwrap();
    let mut n = 0;
    for p in primers {
        let p = p.unwrap().path();
        if p.extension().is_some_and(|e| e == "bvh") {
            let c = load(&p);
            let l = leg_m(&c.skeleton);
            assert!((l - leg).abs() < 0.05, "{}: leg {l} m, the CMU skeleton's {leg} m", p.display());
            let root_y = c.motion.root_pos[0].y;
            assert!((0.5..1.5).contains(&root_y), "{}: root height {root_y} m", p.display());
            n += 1;
        }
    }
    assert!(n >= 4, "{n} primers");

    // What `to_bvh` writes (stream.bvh, rollouts, decoded clips) reads back as the same motion.
    let written = cmu.skeleton.to_bvh(&cmu.motion).write();
    let dir = std::env::temp_dir().join(format!("tedi-units-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("written.bvh");
    std::fs::write(&path, &written).unwrap();
    let back = load(&path);
    assert!((leg_m(&back.skeleton) - leg).abs() < 1e-6);
    let gap = worst_gap((&cmu.skeleton, &cmu.motion), (&back.skeleton, &back.motion));
    assert!(gap < 1e-4, "written and read back: joints {gap} m apart");

    // The streaming writer (`stream.bvh` of `tedi-sim stream`), frame by frame.
    let empty = Motion { fps: 30.0, root_pos: Vec::new(), rotations: Vec::new() };
    let mut w =
        tedi_motion::bvh::BvhStream::new(std::io::Cursor::new(Vec::new()), &cmu.skeleton.to_bvh(&empty)).unwrap();
    for f in 0..60 {
        w.push(&cmu.skeleton.bvh_frame(&cmu.motion, f)).unwrap();
    }
    let buf = w.finish().unwrap().into_inner();
    let path = dir.join("streamed.bvh");
    std::fs::write(&path, &buf).unwrap();
    let streamed = load(&path);
    let gap = worst_gap((&cmu.skeleton, &cmu.motion), (&streamed.skeleton, &streamed.motion));
    assert!(gap < 1e-4, "streamed file: joints {gap} m apart");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A clip on another skeleton is refused with the joints the two do not share and what to do.
#[test]
fn a_clip_on_another_skeleton_is_refused_naming_the_joints_that_differ() {
    let model =
        tedi_motion::load_clip(&repo().join("data/fixtures/cmu/cmu-dance_salsa_01_first480.bvh")).unwrap().skeleton;
    let hahne = repo().join("data/fixtures/cmu/cmu_02_01_walk.bvh");
    let e = tedi_motion::load_clip_on(&hahne, &model).unwrap_err().to_string();
    assert!(e.contains("cmu_02_01_walk.bvh"), "{e}");
    assert!(e.contains("it lacks the model's hip, abdomen"), "{e}");
    assert!(e.contains("it has Hips"), "{e}");
    assert!(e.contains("`tedi-data retarget`"), "{e}");
}
