//! Prints the layouts of every wire type as JSON (`panoptes_proto::layout::to_json()`), so
//! clients in other languages can check their definitions against the Rust ones:
//!
//! ```text
//! cargo run -q -p panoptes-proto --example layouts
//! ```
//!
//! The Python client's `tests/test_layouts.py` compares its ctypes structures with this output.

fn main() {
    println!("{}", panoptes_proto::layout::to_json());
}
