//! The style table end to end on the fuzzers' small blob (`fuzz/small.tedi`, a random network
//! whose seed also draws three styles): the fast group norm with a style's offsets against
//! the reference, "any" as the unstyled network, a switch that changes the stream and blends,
//! the live `style` command, and every malformed table refused with what is wrong.

use tedi_core::blob::Model;
use tedi_core::blob_write::{AlignedBlob, Spec};
use tedi_core::check::check_layer;
use tedi_core::live::Live;
use tedi_core::stream::{Primer, Streamer};
use tedi_core::style::{FilmOffset, StyleMix};
use tedi_core::{Error, Section};

const SMALL: &[u8] = include_bytes!("../../fuzz/small.tedi");

fn stream(blob: &[u8], style: Option<(usize, u32)>, frames: usize) -> Vec<i16> {
    let a = AlignedBlob::new(blob);
    let m = Model::parse(a.bytes()).unwrap();
    let mut arena = vec![0i16; Streamer::arena_len(&m)];
    let mut st = Streamer::new(&m, 0, &mut arena, Primer::Bundled(0), 7).unwrap();
    if let Some((s, fade)) = style {
        st.set_style(s, fade).unwrap();
    }
    let c = m.dims.channels;
    let mut out = vec![0i16; frames * c];
    for f in out.chunks_exact_mut(c) {
        st.next_frame_with(&Default::default(), f).unwrap();
    }
    out
}

fn parse_err(spec: &Spec) -> Error {
    let a = AlignedBlob::new(&spec.write());
    Model::parse(a.bytes()).map(|_| ()).unwrap_err()
}

#[test]
fn the_small_blob_carries_three_styles() {
    let a = AlignedBlob::new(SMALL);
    let m = Model::parse(a.bytes()).unwrap();
    let t = m.styles.as_ref().expect("seed 82 draws a style table");
    assert_eq!((t.len(), t.name(0), t.index("walk"), t.index("disco")), (3, "any", Some(1), None));
    assert_eq!(t.film_layers(), Spec::of(&m).schedules[0].film.len());
}

#[test]
fn a_styled_fast_group_norm_is_bit_exact_to_the_reference() {
    let a = AlignedBlob::new(SMALL);
    let m = Model::parse(a.bytes()).unwrap();
    let mut arena = vec![0i16; 4 * m.dims.arena_len];
    let mut norms = 0;
    for (si, sched) in m.schedules.iter().enumerate() {
        for layer in 0..m.layers.len() {
            let Some(c) = check_layer(&m, sched, layer, &mut arena, 11 + layer as u32, &mut || 0).unwrap() else {
                continue;
            };
            assert_eq!(c.mismatches, 0, "schedule {si} layer {layer}: {c:?}");
            assert_eq!(c.saturations[0], c.saturations[1], "schedule {si} layer {layer}");
            norms += usize::from(c.kind == tedi_core::check::LayerKind::Norm);
        }
    }
    assert!(norms > 0);
}

#[test]
fn any_is_the_unstyled_network_and_a_style_changes_the_stream() {
    let any = stream(SMALL, None, 24);
    assert_eq!(any, stream(SMALL, Some((0, 0)), 24));
    // The same blob without its table (version 1): "any" is folded into the FiLM tables.
    let a = AlignedBlob::new(SMALL);
    let mut spec = Spec::of(&Model::parse(a.bytes()).unwrap());
    spec.styles = None;
    let unstyled = spec.write();
    assert_eq!(u32::from_le_bytes(unstyled[8..12].try_into().unwrap()), 1);
    assert_eq!(any, stream(&unstyled, None, 24));
    let walk = stream(SMALL, Some((1, 0)), 24);
    let salsa = stream(SMALL, Some((2, 0)), 24);
    assert_ne!(walk, any);
    assert_ne!(walk, salsa);
    // A blend's first pass is still all "any" (the mix at its first frame), so it starts as
    // "any" does and then parts from it and from the style reached at once.
    let blend = stream(SMALL, Some((1, 16)), 24);
    let c = blend.len() / 24;
    assert_eq!(blend[..c], any[..c]);
    assert_ne!(blend, any);
    assert_ne!(blend, walk);
}

#[test]
fn a_half_mix_moves_the_film_values_half_way() {
    let a = AlignedBlob::new(SMALL);
    let m = Model::parse(a.bytes()).unwrap();
    let t = m.styles.as_ref().unwrap();
    let mut half = StyleMix::pure(0);
    half.weights[0] = 1 << 14;
    half.weights[1] = 1 << 14;
    let (mut full, mut mid) = (FilmOffset::new(), FilmOffset::new());
    let mut moved = 0;
    for f in 0..t.film_layers() {
        assert!(!t.offsets(f, &StyleMix::pure(0), &mut full), "any moves nothing");
        assert!(t.offsets(f, &StyleMix::pure(1), &mut full));
        assert!(t.offsets(f, &half, &mut mid));
        for c in 0..full.channels {
            let (a, b) = (full.at(c), mid.at(c));
            // Half of a saturated i16 is not half the saturated value: skip those.
            if a.0.unsigned_abs() < 32767 && a.1.unsigned_abs() < 32767 {
                assert!((a.0 as i32 - 2 * b.0 as i32).abs() <= 1, "layer {f} channel {c}: {a:?} {b:?}");
                assert!((a.1 as i32 - 2 * b.1 as i32).abs() <= 1, "layer {f} channel {c}: {a:?} {b:?}");
                moved += usize::from(a != (0, 0));
            }
        }
    }
    assert!(moved > 0);
}

#[test]
fn the_live_style_command_switches_and_names_what_it_has() {
    let a = AlignedBlob::new(SMALL);
    let m = Model::parse(a.bytes()).unwrap();
    let mut arena = vec![0i16; Streamer::arena_len(&m)];
    let mut st = Streamer::new(&m, 0, &mut arena, Primer::Bundled(0), 7).unwrap();
    let mut live = Live::new();
    let mut answer = String::new();
    let cmd = tedi_core::live::parse(r#"{"cmd":"style","name":"salsa","fade":10}"#).unwrap().command;
    assert!(live.handle(&cmd, &mut st, &m, &mut answer));
    assert_eq!(answer, "{\"ok\":\"style\",\"from\":0,\"until\":10}\n");
    assert_eq!((st.style(), st.style_name(), st.style_blending()), (2, "salsa", true));
    answer.clear();
    let cmd = tedi_core::live::parse(r#"{"cmd":"style","name":"disco"}"#).unwrap().command;
    assert!(!live.handle(&cmd, &mut st, &m, &mut answer));
    assert_eq!(answer, "{\"error\":\"style: no style named 'disco'; this model has: any, walk, salsa\"}\n");
    assert_eq!(st.style(), 2, "a refused switch changes nothing");
    assert_eq!(st.set_style(3, 0), Err(Error::NoSuchStyle { index: 3, available: 3 }));
}

#[test]
fn every_malformed_style_table_is_refused() {
    let a = AlignedBlob::new(SMALL);
    let good = Spec::of(&Model::parse(a.bytes()).unwrap());
    let inconsistent = |e: Error| match e {
        Error::Inconsistent { section: Section::Styles, what, .. } => what,
        Error::TooLarge { what, .. } => what,
        e => panic!("{e}"),
    };
    let mut s = good.clone();
    s.schedules[1].film[0].scale_requant.shift += 1;
    assert!(inconsistent(parse_err(&s)).contains("differs between schedules"));
    let mut s = good.clone();
    s.styles.as_mut().unwrap().exponents[0].1 = 16;
    assert!(inconsistent(parse_err(&s)).contains("exponent"));
    let mut s = good.clone();
    s.styles.as_mut().unwrap().names[2] = s.styles.as_ref().unwrap().names[1];
    assert!(inconsistent(parse_err(&s)).contains("repeated"));
    let mut s = good.clone();
    let t = s.styles.as_mut().unwrap();
    t.names.truncate(1);
    t.changes.clear();
    assert!(inconsistent(parse_err(&s)).contains("style count"));
    // A version-1 header that counts styles.
    let mut b = good.write();
    b[8] = 1;
    let n = b.len();
    let crc = tedi_core::blob::crc32(&b[..n - 4]);
    b[n - 4..].copy_from_slice(&crc.to_le_bytes());
    let e = Model::parse(AlignedBlob::new(&b).bytes()).map(|_| ()).unwrap_err();
    assert!(e.to_string().contains("style count"), "{e}");
    // A truncated table names its section.
    let mut s = good.clone();
    s.styles.as_mut().unwrap().changes[1].pop();
    assert!(matches!(parse_err(&s), Error::Truncated { section: Section::Styles, .. }));
}
