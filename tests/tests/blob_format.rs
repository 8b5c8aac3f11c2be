//! The blob format's writer and reader agree: the committed blob read into a `Spec` and
//! written again is the same bytes, and for random networks (random depths, widths, kernels,
//! skeletons, schedules, primers and contents) `Spec::of(parse(write(spec))) == spec`.

use proptest::prelude::*;
use tedi_core::blob::{arena_len, Dims, Model, NAME_BYTES};
use tedi_core::blob_write::{
    name_field, AffineSpec, AlignedBlob, JointSpec, LayerSpec, PrimerSpec, ScheduleSpec, Spec, StyleTableSpec,
};
use tedi_core::fixed::Requant;
use tedi_core::graph::{Expected, Plan};

const BLOB: &[u8] = include_bytes!("../../models/default/model.tedi");

fn parse_spec(bytes: &[u8]) -> Result<Spec, tedi_core::Error> {
    let blob = AlignedBlob::new(bytes);
    let spec = Spec::of(&Model::parse(blob.bytes())?);
    Ok(spec)
}

#[test]
fn the_committed_blob_is_written_back_byte_for_byte() {
    let spec = parse_spec(BLOB).unwrap();
    assert_eq!(spec.layers.len(), 37);
    assert_eq!(spec.primers.len(), 4);
    let again = spec.write();
    assert_eq!(again.len(), BLOB.len());
    assert!(again == BLOB, "the writer changed bytes of the committed blob");
}

/// A small deterministic generator (the property draws one seed per case).
struct Gen(u64);

impl Gen {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
    fn i32_within(&mut self, limit: i32) -> i32 {
        (self.next() % (2 * limit as u64 + 1)) as i32 - limit
    }
    fn i16(&mut self) -> i16 {
        self.next() as i16
    }
    fn requant(&mut self) -> Requant {
        Requant { multiplier: (1 << 30) + self.below(1 << 30) as i32, shift: self.below(40) as i32 - 30 }
    }
    fn affine(&mut self, n: usize) -> AffineSpec {
        AffineSpec {
            scale: (0..n).map(|_| self.i16()).collect(),
            shift: (0..n).map(|_| self.i16()).collect(),
            scale_requant: self.requant(),
        }
    }
}

/// A random spec the parser accepts: dimensions within its limits, layers as the walk plans
/// them, contents anywhere the format allows.
fn random_spec(seed: u64) -> Spec {
    let mut g = Gen(seed | 1);
    let levels = 1 + g.below(3);
    let groups = 2 * (1 + g.below(2));
    let mut widths = [0usize; 4];
    for w in widths.iter_mut().take(levels) {
        *w = groups * (1 + g.below(5));
    }
    let (joints, contacts) = (1 + g.below(3), g.below(3));
    let channels = 4 + 12 * joints + contacts;
    let window = 8 << (levels - 1);
    let schedules = 1 + g.below(2);
    let primers = g.below(3);
    let mut d = Dims {
        channels,
        joints,
        contacts,
        window,
        levels,
        blocks: 1 + g.below(2),
        mid_blocks: g.below(2),
        groups,
        in_kernel: [1, 3][g.below(2)],
        out_kernel: [1, 3][g.below(2)],
        schedules,
        primers,
        diffusion_levels: 8 + g.below(60),
        fps: 30,
        buffer_frac_bits: 6 + g.below(8) as u32,
        widths,
        layers: 0,
        arena_len: 0,
    };
    let plan = Plan::of(&d);
    d.layers = plan.count;
    let joint_specs = (0..joints)
        .map(|j| JointSpec {
            parent: if j == 0 { -1 } else { g.below(j) as i16 },
            name: name_field(&format!("joint{j}")),
            offset: [g.i32_within(1 << 20), g.i32_within(1 << 20), g.i32_within(1 << 20)],
        })
        .collect();
    let mut film_sizes = Vec::new();
    let layers = plan
        .layers
        .iter()
        .map(|&(e, level)| match e {
            Expected::Conv(s) => conv(&mut g, s.cin, s.cout, s.kernel, s.stride, s.upsample),
            Expected::Skip { cin, cout } if cin != cout => conv(&mut g, cin, cout, 1, 1, false),
            Expected::Skip { .. } => LayerSpec::Rescale(g.requant()),
            Expected::Norm { channels, film } => {
                if film {
                    film_sizes.push(((window >> level) * channels, channels));
                }
                LayerSpec::Norm {
                    channels,
                    groups,
                    eps_q8: (0..groups).map(|_| g.below(1 << 20) as i32).collect(),
                    affine: (!film).then(|| g.affine(channels)),
                }
            }
        })
        .collect();
    let mut max_block = 1;
    let schedule_specs = (0..schedules)
        .map(|_| {
            let block = [1, 2, 4][g.below(3)];
            let history = [0, 4][g.below(2)];
            let slots = (window - history) / block;
            let history = window - slots * block;
            max_block = max_block.max(block);
            let level =
                (0..window).map(|p| if p < history { 0 } else { 1 + g.below(d.diffusion_levels) as u16 }).collect();
            let mut col = || (0..window).map(|_| g.i32_within(1 << 30)).collect::<Vec<_>>();
            let (post_c0, post_ct, post_sigma, noise_a, noise_s) = (col(), col(), col(), col(), col());
            ScheduleSpec {
                history,
                slots,
                block,
                level,
                post_c0,
                post_ct,
                post_sigma,
                noise_a,
                noise_s,
                film: film_sizes.iter().map(|&(n, _)| g.affine(n)).collect(),
            }
        })
        .collect();
    d.arena_len = arena_len(&d, max_block);
    let primer_specs = (0..primers)
        .map(|p| PrimerSpec {
            name: name_field(&format!("primer{p}")),
            frames: (0..window * channels).map(|_| g.i16()).collect(),
        })
        .collect();
    let mut spec = Spec {
        dims: d,
        joints: joint_specs,
        contact_joints: (0..contacts).map(|_| g.below(joints) as u16).collect(),
        mean: (0..channels).map(|_| g.i32_within(1 << 24)).collect(),
        std: (0..channels).map(|_| g.below(1 << 24) as i32).collect(),
        coupling: (0..2 * joints).map(|_| g.requant()).collect(),
        layers,
        schedules: schedule_specs,
        primers: primer_specs,
        styles: None,
    };
    // Half the cases carry a style table: every schedule's FiLM layer then shares the first
    // schedule's scale requantisation, as the parser requires.
    let styles = (g.below(2) == 1).then(|| {
        let first: Vec<Requant> = spec.schedules[0].film.iter().map(|a| a.scale_requant).collect();
        for s in spec.schedules.iter_mut() {
            for (a, &r) in s.film.iter_mut().zip(&first) {
                a.scale_requant = r;
            }
        }
        let n = 2 + g.below(4);
        let mut byte = || g.next() as i8;
        StyleTableSpec {
            names: (0..n)
                .map(|i| name_field(if i == 0 { "any" } else { ["walk", "salsa", "run", "idle"][i - 1] }))
                .collect(),
            exponents: film_sizes.iter().map(|_| ((byte() as u8) % 16, (byte() as u8) % 16)).collect(),
            changes: (1..n)
                .map(|_| {
                    film_sizes
                        .iter()
                        .map(|&(_, ch)| ((0..ch).map(|_| byte()).collect(), (0..ch).map(|_| byte()).collect()))
                        .collect()
                })
                .collect(),
        }
    });
    spec.styles = styles;
    spec
}

fn conv(g: &mut Gen, cin: usize, cout: usize, kernel: usize, stride: usize, upsample: bool) -> LayerSpec {
    LayerSpec::Conv {
        cin,
        cout,
        kernel,
        stride,
        upsample,
        weights: (0..cout * kernel * cin).map(|_| g.next() as i8).collect(),
        bias: (0..cout).map(|_| g.i32_within(1 << 20)).collect(),
        requant: (0..cout).map(|_| g.requant()).collect(),
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

    #[test]
    fn parse_of_write_is_the_identity(seed in any::<u64>()) {
        let spec = random_spec(seed);
        let bytes = spec.write();
        let back = parse_spec(&bytes).map_err(|e| TestCaseError::fail(format!("{e}: {:?}", spec.dims)))?;
        prop_assert_eq!(&back, &spec);
        // And the bytes are what the writer makes of what it read.
        prop_assert!(back.write() == bytes);
    }
}

#[test]
fn a_name_field_is_nul_padded_and_cut_at_its_size() {
    assert_eq!(&name_field("hip")[..4], b"hip\0");
    let long = "a".repeat(NAME_BYTES + 5);
    assert_eq!(name_field(&long), [b'a'; NAME_BYTES]);
}

/// The seed of `fuzz/small.tedi`: a random network with three levels, two blocks a level and
/// a middle block, two schedules and two primers (every section of the format), small enough
/// (16 KiB; seed 82 also draws a style table) that a fuzzer edits and parses it thousands of times a second.
const SMALL_SEED: u64 = 82;

#[test]
fn the_fuzzers_small_blob_is_the_seeded_random_network() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/small.tedi");
    let spec = random_spec(SMALL_SEED);
    assert_eq!((spec.dims.levels, spec.dims.schedules, spec.dims.primers), (3, 2, 2));
    let bytes = spec.write();
    // `TEDI_WRITE_SMALL_BLOB=1` writes it (after a change of the format or the generator).
    if std::env::var_os("TEDI_WRITE_SMALL_BLOB").is_some() {
        std::fs::write(&path, &bytes).unwrap();
    }
    let committed = std::fs::read(&path).unwrap_or_default();
    assert!(committed == bytes, "fuzz/small.tedi is not random_spec({SMALL_SEED}).write() ({} bytes)", bytes.len());
    parse_spec(&committed).unwrap();
}
