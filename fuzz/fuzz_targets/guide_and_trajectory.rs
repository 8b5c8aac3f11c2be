//! A guide clip (BVH text on the model's skeleton) and a trajectory CSV, split from one
//! input at the first NUL byte; whatever parses goes into the fixed-point streamer, and one
//! input in eight (the CSV's length a multiple of 8) streams a frame with them: a pass is
//! the slow part, and parsing and the streamer's checks are where the inputs bite.
#![no_main]
use libfuzzer_sys::fuzz_target;
use tedi_core::stream::{Guide, Primer, Streamer, Trajectory};
use tedi_motion::features;
use tedi_motion::trajectory::{read_trajectory_csv, trajectory_root_channels};
use tedi_sim::model::{quantize_frames, skeleton, to_buffer};

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    let (guide_text, csv) = text.split_once('\0').unwrap_or((&text, ""));
    let model = tedi_fuzz::model();
    // Built once: the skeleton comes from the model's metadata JSON.
    static SKELETON: std::sync::OnceLock<Option<tedi_motion::skeleton::Skeleton>> = std::sync::OnceLock::new();
    let Some(skel) = SKELETON.get_or_init(|| skeleton(model).ok()) else { return };
    let guide = tedi_motion::clip_text_on(guide_text, skel)
        .ok()
        .map(|m| quantize_frames(model, &features::encode(skel, &m).0));
    let root: Option<Vec<i16>> = read_trajectory_csv(csv).ok().map(|pts| {
        trajectory_root_channels(&pts).iter().flat_map(|r| (0..3).map(move |k| to_buffer(model, k, r[k]))).collect()
    });
    if guide.is_none() && root.is_none() {
        return;
    }
    let mut arena = vec![0i16; Streamer::arena_len(model)];
    let Ok(mut st) = Streamer::new(model, 1, &mut arena, Primer::Bundled(0), 1) else { return };
    if let Some(g) = &guide {
        let _ = st.add_guide(Guide { at: 3, frames: g });
    }
    if let Some(r) = &root {
        let _ = st.set_trajectory(Some(Trajectory { at: 0, root: r }));
    }
    if csv.len() % 8 == 0 {
        let mut frame = vec![0i16; model.dims.channels];
        let _ = st.next_frame(&mut frame);
    }
});
