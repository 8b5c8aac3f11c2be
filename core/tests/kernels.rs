//! The fast conv and group-norm paths against the scalar reference, layer by layer, and the
//! fast posterior step against its definition, on the committed blob (the firmware runs the same check on the part with the assembly kernels:
//! `kernel_check_under_qemu_matches_the_host` in `tests/tests/firmware.rs`).

use tedi_core::blob::{Layer, Model};
use tedi_core::check::{check_layer, check_posterior, LayerKind};

const BLOB: &[u8] = include_bytes!("../../models/default/model.tedi");

fn aligned(bytes: &[u8]) -> Vec<u32> {
    let mut w = vec![0u32; bytes.len().div_ceil(4)];
    bytemuck::cast_slice_mut::<u32, u8>(&mut w)[..bytes.len()].copy_from_slice(bytes);
    w
}

#[test]
fn every_conv_and_norm_layer_of_the_blob_is_bit_exact_to_the_reference() {
    let storage = aligned(BLOB);
    let m = Model::parse(&bytemuck::cast_slice::<u32, u8>(&storage)[..BLOB.len()]).unwrap();
    let mut arena = vec![0i16; m.dims.arena_len];
    let mut checked = [0usize; 3];
    let mut clamps = 0u32;
    for (si, sched) in m.schedules.iter().enumerate() {
        for layer in 0..m.layers.len() {
            let seed = 0x9E37_79B9 ^ (layer as u32 * 7919) ^ si as u32;
            let Some(c) = check_layer(&m, sched, layer, &mut arena, seed, &mut || 0).unwrap() else {
                assert!(matches!(m.layers[layer], Layer::Rescale(_)), "layer {layer} was not checked");
                continue;
            };
            assert_eq!(c.mismatches, 0, "schedule {si} layer {layer}: {c:?}");
            assert_eq!(c.saturations[0], c.saturations[1], "schedule {si} layer {layer}: clamp counts");
            assert!(c.values > 0 && c.work > 0);
            checked[match c.kind {
                LayerKind::Conv => 0,
                LayerKind::ConvWithSkip => 1,
                LayerKind::Norm => 2,
                LayerKind::Posterior => unreachable!("check_layer checks layers"),
            }] += 1;
            clamps += c.saturations[0];
        }
    }
    // Per schedule: 14 convs alone (input, 2 down, 2 up, output, 2 skip convs, the first
    // conv of each of the 6 blocks), 6 second convs with their skip, 13 norms.
    let per = m.schedules.len();
    assert_eq!(checked, [14 * per, 6 * per, 13 * per], "layers checked {checked:?}");
    // The inputs reach full i16 range, so some outputs clamp: the counts were compared.
    assert!(clamps > 0, "no clamp was exercised");
}

#[test]
fn the_posterior_step_of_every_schedule_is_bit_exact_to_its_definition() {
    let storage = aligned(BLOB);
    let m = Model::parse(&bytemuck::cast_slice::<u32, u8>(&storage)[..BLOB.len()]).unwrap();
    let mut arena = vec![0i16; m.dims.arena_len];
    for (si, sched) in m.schedules.iter().enumerate() {
        let c = check_posterior(&m, sched, &mut arena, 7 + si as u32, &mut || 0).unwrap();
        assert_eq!((c.kind, c.layer), (LayerKind::Posterior, m.layers.len()));
        assert_eq!(c.mismatches, 0, "schedule {si}: {c:?}");
        assert_eq!(c.saturations[0], c.saturations[1], "schedule {si}: clamp counts");
        // The slots after the history, and the row at the largest coefficients.
        assert_eq!(c.values, (m.dims.window - sched.history + 1) * m.dims.channels);
        assert!(c.saturations[0] > 20, "schedule {si}: the clamps were exercised ({c:?})");
    }
    assert!(check_posterior(&m, &m.schedules[0], &mut arena[..3 * m.dims.channels - 1], 1, &mut || 0).is_err());
}

#[test]
fn a_corrupted_fast_output_would_be_seen() {
    // The check compares real outputs: a different seed changes the output checksum.
    let storage = aligned(BLOB);
    let m = Model::parse(&bytemuck::cast_slice::<u32, u8>(&storage)[..BLOB.len()]).unwrap();
    let mut arena = vec![0i16; m.dims.arena_len];
    let a = check_layer(&m, &m.schedules[0], 2, &mut arena, 1, &mut || 0).unwrap().unwrap();
    let b = check_layer(&m, &m.schedules[0], 2, &mut arena, 2, &mut || 0).unwrap().unwrap();
    assert_ne!(a.crc, b.crc);
    assert_eq!(a.values, 64 * 64);
    assert_eq!(a.work, 64 * 64 * 3 * 64);
}
