//! Prints the `sim-surround` rig as a rig file:
//! `cargo run -p panoptes-bev --example sim_rig -- [W H M_PER_PX] > rig.toml`.

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let num = |i: usize, d: f64| args.get(i).and_then(|a| a.parse().ok()).unwrap_or(d);
    let rig = panoptes_bev::sim::sim_rig(num(0, 1280.0) as u32, num(1, 800.0) as u32, num(2, 0.01));
    print!("{}", rig.to_toml()?);
    Ok(())
}
