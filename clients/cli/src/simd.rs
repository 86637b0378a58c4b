//! `panoptes simd`: the CPU, the SIMD levels it has, the level `PANOPTES_SIMD` selects and the
//! level every run-time-dispatched kernel runs at (no daemon needed). The same facts belong in
//! a bug report about speed.

use std::io::Write;

use panoptes_simd::Level;
use serde_json::{Map, Value, json};

/// Every dispatched kernel of every crate, with the level it runs at now.
#[must_use]
pub fn kernels() -> panoptes_simd::KernelLevels {
    let mut all = panoptes_codec::simd_kernels();
    all.extend(panoptes_repr::simd_kernels());
    all.extend(panoptes_remap::simd_kernels());
    all.extend(panoptes_bev::simd_kernels());
    all
}

/// Prints the report; exits 2 when `PANOPTES_SIMD` names no level.
pub fn run(json_out: bool, out: &mut impl Write) -> anyhow::Result<i32> {
    if let Some(e) = panoptes_simd::env_error() {
        eprintln!("panoptes: error: {e}");
        return Ok(2);
    }
    let cpu = panoptes_simd::cpu_info();
    let available: Vec<&str> = panoptes_simd::available()
        .into_iter()
        .map(Level::name)
        .collect();
    let selected = panoptes_simd::selected();
    let kernels = kernels();
    if json_out {
        let k: Map<String, Value> = kernels
            .iter()
            .map(|(name, level)| ((*name).to_string(), Value::from(level.name())))
            .collect();
        let v = json!({
            "cpu": cpu.model,
            "vendor": cpu.vendor,
            "arch": cpu.arch,
            "available": available,
            "requested": panoptes_simd::cap().name(),
            "selected": selected.name(),
            "kernels": k,
        });
        writeln!(out, "{v}")?;
        return Ok(0);
    }
    writeln!(
        out,
        "cpu:       {} ({}, {})",
        cpu.model, cpu.vendor, cpu.arch
    )?;
    writeln!(out, "available: {}", available.join(" "))?;
    writeln!(
        out,
        "selected:  {} (PANOPTES_SIMD={})",
        selected.name(),
        panoptes_simd::cap().name()
    )?;
    writeln!(out, "{:<24} LEVEL", "KERNEL")?;
    for (name, level) in &kernels {
        writeln!(out, "{name:<24} {level}")?;
    }
    Ok(0)
}
