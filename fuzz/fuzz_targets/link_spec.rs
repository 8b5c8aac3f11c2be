//! Servo-link specs (`--servo`): one link, or groups `LINK=SERVOS;...` of the bundled
//! upper-body rig, each group's channels and baud rate checked on its part of the rig.
#![no_main]
use libfuzzer_sys::fuzz_target;
use tedi_core::rig::Rig;
use tedi_sim::servo;

fn rig() -> &'static Rig<'static> {
    static RIG: std::sync::OnceLock<Rig<'static>> = std::sync::OnceLock::new();
    RIG.get_or_init(|| {
        Rig::parse(tedi_sim::stream::UPPER_BODY_RIG.as_bytes(), tedi_fuzz::model()).expect("the bundled rig parses")
    })
}

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    let _ = servo::parse_link(&text);
    let rig = rig();
    if let Ok(groups) = servo::parse_links(&text, rig) {
        let mut seen = vec![false; rig.servos.len()];
        for g in &groups {
            for &i in &g.servos {
                assert!(!std::mem::replace(&mut seen[i], true), "servo {i} in two groups: {text:?}");
            }
            let sub = servo::sub_rig(rig, &g.servos);
            let _ = servo::check_channels(&g.spec, &sub);
            let _ = servo::link_baud(&g.spec, &sub, None);
        }
        assert!(seen.iter().all(|&s| s), "a servo in no group: {text:?}");
    }
});
