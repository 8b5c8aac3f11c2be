//! `tedi-data`, the data-preparation binary without the training stack: a dataset from the
//! bundled CMU fixtures, its summary, a round trip, and a bad option refused by name.

use std::path::Path;
use std::process::Command;

fn fixture_path() -> &'static str {
    "data/fixtures/cmu/cmu-dance_salsa_01_first480.bvh"
}

fn tedi_data(args: &[&str]) -> (bool, String) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = Command::new(env!("CARGO_BIN_EXE_tedi-data")).args(args).current_dir(&root).output().unwrap();
    (out.status.success(), String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr))
}

#[test]
fn dataset_summary_and_roundtrip_run_without_the_training_stack() {
    let dir = std::env::temp_dir().join(format!("tedi-data-{}", std::process::id()));
    let clips = dir.join("clips");
    std::fs::create_dir_all(&clips).unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    for name in ["a.bvh", "b.bvh", "c.bvh"] {
        std::fs::copy(root.join("data/fixtures/cmu/cmu-dance_salsa_01_first480.bvh"), clips.join(name)).unwrap();
    }
    let ds = dir.join("fixtures.tedids");
    let ds_arg = ds.to_str().unwrap();
    let (ok, text) =
        tedi_data(&["dataset", "--input", clips.to_str().unwrap(), "--output", ds_arg, "--keep-rest-frames"]);
    assert!(ok, "{text}");
    assert!(text.contains("clips") && text.contains("channels    260"), "{text}");
    let (ok, summary) = tedi_data(&["summary", ds_arg]);
    assert!(ok && summary.contains("profile     cmu-dance"), "{summary}");
    let (ok, rt) = tedi_data(&["roundtrip", "data/fixtures/cmu"]);
    assert!(ok && rt.contains("4 clips: mean"), "{rt}");
    let (ok, bad) =
        tedi_data(&["dataset", "--input", clips.to_str().unwrap(), "--output", ds_arg, "--val-fraction", "1.5"]);
    assert!(!ok && bad.contains("--val-fraction"), "{bad}");
    // A filmstrip's panel count is bounded (100000 panels asked for 26 GB and aborted).
    let png = dir.join("strip.png");
    for n in ["0", "100000"] {
        let (ok, text) = tedi_data(&["render", fixture_path(), "--output", png.to_str().unwrap(), "--panels", n]);
        assert!(!ok && text.contains("a filmstrip has 1 to 64 panels") && !text.contains("panicked"), "{text}");
        assert!(!png.exists());
    }
    // Clips of two skeletons cannot make one dataset: the error names the clip and the joints.
    let (ok, mixed) = tedi_data(&["dataset", "--input", "data/fixtures/cmu", "--output", ds_arg]);
    assert!(!ok && mixed.contains("skeleton differs") && mixed.contains("lacks"), "{mixed}");
    // Several folders of one skeleton make one dataset, each clip named after its folder.
    let more = dir.join("more");
    std::fs::create_dir_all(&more).unwrap();
    std::fs::copy(root.join("data/fixtures/cmu/cmu-dance_salsa_01_first480.bvh"), more.join("a.bvh")).unwrap();
    let two = dir.join("two.tedids");
    let (ok, text) = tedi_data(&[
        "dataset",
        "--input",
        clips.to_str().unwrap(),
        "--input",
        more.to_str().unwrap(),
        "--output",
        two.to_str().unwrap(),
        "--keep-rest-frames",
    ]);
    assert!(ok, "{text}");
    let ds2 = tedi_motion::dataset::Dataset::load(&two).unwrap();
    let mut names: Vec<&str> = ds2.header.clips.iter().map(|c| c.name.as_str()).collect();
    names.sort();
    assert_eq!(names, ["clips/a.bvh", "clips/b.bvh", "clips/c.bvh", "more/a.bvh"]);
    let (ok, same) = tedi_data(&[
        "dataset",
        "--input",
        clips.to_str().unwrap(),
        "--input",
        clips.to_str().unwrap(),
        "--output",
        ds_arg,
    ]);
    assert!(!ok && same.contains("two --input folders are named 'clips'"), "{same}");
    // A hierarchy no profile knows: each profile's missing joints named.
    let alien = dir.join("alien.bvh");
    let text = std::fs::read_to_string(root.join(fixture_path())).unwrap().replace("hip", "pelvis");
    std::fs::write(&alien, text).unwrap();
    let (ok, unknown) = tedi_data(&["roundtrip", alien.to_str().unwrap()]);
    assert!(!ok && unknown.contains("cmu-dance needs hip"), "{unknown}");
    // Every other bad input: refused, named, no panic.
    let empty = dir.join("empty");
    std::fs::write(&empty, b"").unwrap();
    let fixture = "data/fixtures/cmu/cmu-dance_salsa_01_first480.bvh";
    let png = dir.join("x.png");
    for (args, says) in [
        (vec!["dataset", "--input", "/nonexistent", "--output", ds_arg], "/nonexistent"),
        (vec!["dataset", "--input", clips.to_str().unwrap(), "--output", ds_arg, "--speeds", "3"], "--speeds"),
        (vec!["summary", empty.to_str().unwrap()], "truncated"),
        (vec!["roundtrip", "nope"], "neither a file nor a folder"),
        (
            vec!["render", fixture, "--output", png.to_str().unwrap(), "--start", "10", "--end", "5"],
            "--start 10 is after --end 5",
        ),
        (vec!["render", "nope.bvh", "--output", png.to_str().unwrap()], "nope.bvh"),
        (vec!["contact-stats"], "no input"),
    ] {
        let (ok, text) = tedi_data(&args);
        assert!(!ok && text.contains(says) && !text.contains("panicked"), "{args:?}: {text}");
    }
    assert!(!png.exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A skeleton described by a profile file instead of code: the file that restates the built-in
/// cmu-hahne profile makes the same dataset (features bit for bit), its `rename` gives the
/// joints the model's names, and a bad profile is refused by field or by joint.
#[test]
fn a_profile_file_describes_a_skeleton_without_code() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let dir = std::env::temp_dir().join(format!("tedi-profile-{}", std::process::id()));
    let clips = dir.join("walk");
    std::fs::create_dir_all(&clips).unwrap();
    std::fs::copy(root.join("data/fixtures/cmu/cmu_02_01_walk.bvh"), clips.join("walk.bvh")).unwrap();
    let profile = |extra: &str| {
        format!(
            r#"{{"name": "cmu-hahne", "unit_m": {}, "root": "Hips",
                "drop_containing": ["FingerBase", "HandIndex", "Fingers", "Thumb"],
                "contacts": {{"left_heel": "LeftFoot", "left_toe": "LeftToeBase",
                              "right_heel": "RightFoot", "right_toe": "RightToeBase"}},
                "heading": ["LeftUpLeg", "RightUpLeg", "Spine1"], "mirror": "left-right-prefix",
                "retarget": {{"reference_frame": 0, "reference_pose": "model"}}{extra}}}"#,
            (1.0 / 0.45) * 2.54 / 100.0
        )
    };
    let write = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        p.to_str().unwrap().to_string()
    };
    let build = |out: &str, profile: Option<&str>| {
        let out = dir.join(out);
        let mut args = vec!["dataset", "--input", clips.to_str().unwrap(), "--output", out.to_str().unwrap()];
        if let Some(p) = profile {
            args.extend(["--profile", p]);
        }
        let (ok, text) = tedi_data(&args);
        (ok, text, out)
    };
    let (ok, text, detected) = build("detected.tedids", None);
    assert!(ok, "{text}");
    let same = write("same.json", &profile(""));
    let (ok, text, from_file) = build("file.tedids", Some(&same));
    assert!(ok, "{text}");
    let (a, b) = (
        tedi_motion::dataset::Dataset::load(&detected).unwrap(),
        tedi_motion::dataset::Dataset::load(&from_file).unwrap(),
    );
    assert_eq!(a.data, b.data, "the profile file reads the clip as the built-in profile does");
    assert_eq!(a.header.skeleton, b.header.skeleton);
    // The dataset records each source's licence: the built-in profile's, or the file's (none
    // stated, or a non-commercial one, which the summary flags).
    assert!(a.header.sources[0].terms.contains("mocap.cs.cmu.edu") && a.header.sources[0].commercial == Some(true));
    assert!(text.contains("licence not stated"), "{text}");
    assert_eq!(b.header.non_commercial_sources().len(), 1);
    let nc = write("nc.json", &profile(r#", "licence": {"terms": "studio captures, CC BY-NC", "commercial": false}"#));
    let (ok, text, out) = build("nc.tedids", Some(&nc));
    assert!(ok && text.contains("studio captures, CC BY-NC; NON-COMMERCIAL"), "{text}");
    let nc = tedi_motion::dataset::Dataset::load(&out).unwrap();
    assert_eq!(nc.header.sources[0].commercial, Some(false));
    let empty = write("empty.json", &profile(r#", "licence": {"terms": " ", "commercial": true}"#));
    let (ok, text, _) = build("empty.tedids", Some(&empty));
    assert!(!ok && text.contains("licence.terms must not be empty"), "{text}");
    // Renamed joints keep their place in the skeleton under the model's names.
    let renamed = write("renamed.json", &profile(r#", "rename": {"Hips": "hip", "LeftUpLeg": "lThigh"}"#));
    let (ok, text, out) = build("renamed.tedids", Some(&renamed));
    assert!(ok, "{text}");
    let r = tedi_motion::dataset::Dataset::load(&out).unwrap();
    let names: Vec<&str> = r.header.skeleton.joints.iter().map(|j| j.name.as_str()).collect();
    assert_eq!(names[0], "hip");
    assert!(names.contains(&"lThigh") && !names.contains(&"LeftUpLeg"), "{names:?}");
    assert_eq!(r.data, a.data);
    // Refusals: an unknown field, a bad value, joints the file lacks (all of them named).
    for (name, text, says) in [
        ("typo.json", profile(r#", "renam": {}"#), "unknown field `renam`"),
        ("mirror.json", profile("").replace("left-right-prefix", "sideways"), "mirror must be"),
        ("unit.json", profile("").replace("\"unit_m\": 0.0", "\"unit_m\": -1.0"), "unit_m"),
        (
            "joints.json",
            profile("").replace("LeftFoot\"", "LeftFut\"").replace("Spine1", "Spine9"),
            "lacks: LeftFut, Spine9",
        ),
    ] {
        let p = write(name, &text);
        let (ok, out, _) = build("bad.tedids", Some(&p));
        assert!(!ok && out.contains(says) && !out.contains("panicked"), "{name}: {out}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The default model's recipe in small: two folders holding one take in two conversions (kept
/// once), a third clip of another source, style labels, a split per style, and each source's
/// licence in the dataset (the non-commercial one flagged by the summary).
#[test]
fn styled_dataset_keeps_each_take_once_and_records_every_source_licence() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let dir = std::env::temp_dir().join(format!("tedi-data-styles-{}", std::process::id()));
    let (daz, hahne) = (dir.join("daz"), dir.join("hahne"));
    for d in [&daz, &hahne] {
        std::fs::create_dir_all(d.join("02")).unwrap();
    }
    std::fs::copy(root.join("data/fixtures/cmu-pair/daz_02_01.bvh"), daz.join("02/02_01.bvh")).unwrap();
    std::fs::copy(root.join("data/fixtures/cmu-pair/hahne_02_01.bvh"), hahne.join("02/02_01.bvh")).unwrap();
    std::fs::copy(root.join("data/fixtures/cmu/cmu_05_06_dance.bvh"), hahne.join("02/05_06.bvh")).unwrap();
    let labels = dir.join("styles.txt");
    std::fs::write(&labels, "# test\ndaz/02/ walk\nhahne/02/05_06 modern\nhahne/09/ run\n").unwrap();
    let ds = dir.join("styled.tedids");
    let args = |extra: &[&str]| {
        let mut a = vec!["dataset", "--input", daz.to_str().unwrap(), "--input", hahne.to_str().unwrap()];
        a.extend_from_slice(&["--output", ds.to_str().unwrap(), "--retarget", "--once-per-take"]);
        a.extend_from_slice(extra);
        a.into_iter().map(str::to_string).collect::<Vec<_>>()
    };
    let run = |a: Vec<String>| tedi_data(&a.iter().map(String::as_str).collect::<Vec<_>>());
    let (ok, text) = run(args(&["--styles", labels.to_str().unwrap(), "--val-min-seconds", "1"]));
    assert!(ok, "{text}");
    assert!(text.contains("hahne/02/02_01.bvh: the same take as daz/02/02_01.bvh, kept"), "{text}");
    assert!(text.contains("line 4 of the style labels ('hahne/09/') labels no clip"), "{text}");
    assert!(text.contains("style       modern") && text.contains("style       walk"), "{text}");
    assert!(
        text.contains("source      cmu-dance (1 clips)") && text.contains("source      cmu-hahne (1 clips)"),
        "{text}"
    );
    let data = tedi_motion::dataset::Dataset::load(&ds).unwrap();
    let h = &data.header;
    assert_eq!(h.styles, ["modern", "walk"]);
    let names: Vec<(&str, Option<&str>)> = h.clips.iter().map(|c| (c.name.as_str(), c.style.as_deref())).collect();
    assert_eq!(names, [("daz/02/02_01.bvh", Some("walk")), ("hahne/02/05_06.bvh", Some("modern"))]);
    assert!(h.sources.iter().all(|s| s.commercial == Some(true) && s.terms.contains("CMU")), "{:?}", h.sources);
    assert!(h.non_commercial_sources().is_empty());
    // A clip no line labels is refused by name, and --once-per-take needs several folders.
    std::fs::write(&labels, "daz/02/ walk\n").unwrap();
    let (ok, text) = run(args(&["--styles", labels.to_str().unwrap()]));
    assert!(!ok && text.contains("no line labels 1 clip(s): hahne/02/05_06.bvh"), "{text}");
    let one = ["dataset", "--input", daz.to_str().unwrap(), "--output", ds.to_str().unwrap(), "--once-per-take"];
    let (ok, text) = tedi_data(&one);
    assert!(!ok && text.contains("--once-per-take compares the files of several --input folders"), "{text}");
    std::fs::remove_dir_all(&dir).ok();
}
