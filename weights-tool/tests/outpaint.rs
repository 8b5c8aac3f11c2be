//! The outpainting baseline's mechanics: each window in-paints its first frames with the end
//! of the previous one, and costs `steps` passes per window.

use std::path::PathBuf;
use tedi_weights::bundle::Bundle;
use tedi_weights::outpaint::Outpainter;

fn model_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/default")
}

#[test]
fn windows_continue_from_the_previous_window_and_cost_steps_passes() {
    let b = Bundle::load(&model_dir()).unwrap();
    let c = b.meta.channels;
    let primer = b.primer(&b.primer_names()[0]).unwrap();
    let (overlap, steps) = (16, 8);
    let mut o = Outpainter::new(&b.model, &b.config, c, &primer, overlap, steps, 7).unwrap();
    assert_eq!(o.steps.len(), steps);
    assert!(o.steps.windows(2).all(|w| w[1] < w[0]), "levels fall: {:?}", o.steps);
    assert_eq!(o.steps[0], b.config.diffusion.levels);
    let first = o.next_window();
    assert_eq!(first.len(), (b.config.model.window - overlap) * c);
    // The first window's known frames are the primer's first frames, exactly (level 0).
    assert_eq!(&o.last_window[..overlap * c], &primer[..overlap * c]);
    let second = o.next_window();
    assert_eq!(o.passes, 2 * steps);
    // The second window starts with the first window's last frames, exactly.
    assert_eq!(&o.last_window[..overlap * c], &first[first.len() - overlap * c..]);
    assert!(first.iter().chain(&second).all(|v| v.is_finite()));
    // And the new part moves on: it is not a copy of the context.
    let d: f32 = second[..c].iter().zip(&first[first.len() - c..]).map(|(a, b)| (a - b).abs()).sum();
    assert!(d > 0.0);
}

#[test]
fn bad_outpainting_settings_are_named() {
    let b = Bundle::load(&model_dir()).unwrap();
    let c = b.meta.channels;
    let primer = b.primer(&b.primer_names()[0]).unwrap();
    let err =
        |overlap, steps| Outpainter::new(&b.model, &b.config, c, &primer, overlap, steps, 1).err().unwrap().to_string();
    assert!(err(0, 8).contains("overlap"));
    assert!(err(64, 8).contains("overlap"));
    assert!(err(16, 0).contains("steps"));
    assert!(err(16, 65).contains("steps"));
    assert!(Outpainter::new(&b.model, &b.config, c, &primer[..3 * c], 16, 8, 1)
        .err()
        .unwrap()
        .to_string()
        .contains("primer"));
}
