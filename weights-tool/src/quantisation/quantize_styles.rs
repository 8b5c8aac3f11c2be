//! The style table of a blob (`tedi_core::style`): the schedules' FiLM tables with the "any"
//! row folded in share one scale per FiLM layer (a style's change is stored in that layer's
//! units, whichever schedule runs), wide enough for every style's values; each style's change
//! from "any" is `i8` per channel times a power of two per layer.

use crate::mirror::{FloatNet, Q10};
use anyhow::{bail, Result};
use tedi_core::blob_write::{name_field, StyleTableSpec};
use tedi_core::style::{MAX_STYLED_CHANNELS, MAX_STYLES, MAX_STYLE_EXPONENT};

/// Every FiLM layer's `(da, db)` per style (one-hot mixes, "any" first, whose change is zero).
pub type StyleChanges = Vec<Vec<(Vec<f64>, Vec<f64>)>>;

/// The one-hot mix of style `s` of `n`.
pub fn one_hot(s: usize, n: usize) -> Vec<f64> {
    (0..n).map(|i| if i == s { 1.0 } else { 0.0 }).collect()
}

/// Each style's changes, checked against the core's capacities: `names` are the dataset's
/// styles (the table's rows after "any").
pub fn style_changes(net: &FloatNet, names: &[String]) -> Result<StyleChanges> {
    let n = net.style.len();
    if n != names.len() + 1 {
        bail!("the style table has {n} rows but the model names {} styles besides \"any\"", names.len());
    }
    if n > MAX_STYLES {
        bail!("{n} styles (\"any\" included); a blob holds at most {MAX_STYLES}");
    }
    let changes: StyleChanges = (0..n).map(|s| net.style_changes(&one_hot(s, n))).collect();
    for (f, (a, _)) in changes[0].iter().enumerate() {
        if a.len() > MAX_STYLED_CHANNELS {
            bail!("FiLM layer {f} has {} channels; a styled blob takes at most {MAX_STYLED_CHANNELS}", a.len());
        }
    }
    for name in names {
        if name.is_empty() || name.len() > tedi_core::blob::NAME_BYTES || name == tedi_motion::styles::ANY {
            bail!("style name '{name}' must be 1-16 bytes and not \"any\"");
        }
    }
    Ok(changes)
}

/// Per FiLM layer, the largest `|A + da|` over every schedule's table, position and style:
/// the shared scale (`/ 32767`) of that layer's FiLM values.
pub fn shared_scale_max(films: &[Vec<(Vec<f64>, Vec<f64>)>], changes: &StyleChanges) -> Vec<f64> {
    let layers = films.first().map_or(0, |f| f.len());
    (0..layers)
        .map(|f| {
            let mut m = 1e-9f64;
            for sched in films {
                let a = &sched[f].0;
                let ch = changes[0][f].0.len().max(1);
                for (i, &v) in a.iter().enumerate() {
                    for style in changes {
                        m = m.max((v + style[f].0[i % ch]).abs());
                    }
                }
            }
            m
        })
        .collect()
}

/// The smallest exponent that puts every value of `v` (in stored units) within an i8.
fn exponent(values: impl Iterator<Item = f64>) -> Result<u8> {
    let m = values.fold(0f64, |m, v| m.max(v.abs()));
    let e = (0..=MAX_STYLE_EXPONENT).find(|&e| m / 2f64.powi(e as i32) <= 127.0);
    e.ok_or_else(|| anyhow::anyhow!("a style's FiLM change of {m:.0} units does not fit i8 x 2^{MAX_STYLE_EXPONENT}"))
}

/// The blob's table: `scale_units[f]` is FiLM layer `f`'s scale (the value of one stored unit
/// of its `A`); shifts are Q10.
pub fn table_spec(names: &[String], changes: &StyleChanges, scale_units: &[f64]) -> Result<StyleTableSpec> {
    let layers = scale_units.len();
    let mut exponents = Vec::with_capacity(layers);
    for f in 0..layers {
        let ea = exponent(changes.iter().flat_map(|s| s[f].0.iter().map(|v| v / scale_units[f])))?;
        let eb = exponent(changes.iter().flat_map(|s| s[f].1.iter().map(|v| v / Q10)))?;
        exponents.push((ea, eb));
    }
    let q = |v: f64, unit: f64, e: u8| (v / unit / 2f64.powi(e as i32)).round().clamp(-127.0, 127.0) as i8;
    let rows = changes
        .iter()
        .skip(1)
        .map(|s| {
            (0..layers)
                .map(|f| {
                    let (ea, eb) = exponents[f];
                    let a = s[f].0.iter().map(|&v| q(v, scale_units[f], ea)).collect();
                    let b = s[f].1.iter().map(|&v| q(v, Q10, eb)).collect();
                    (a, b)
                })
                .collect()
        })
        .collect();
    let names = std::iter::once(tedi_motion::styles::ANY).chain(names.iter().map(String::as_str)).map(name_field);
    Ok(StyleTableSpec { names: names.collect(), exponents, changes: rows })
}
