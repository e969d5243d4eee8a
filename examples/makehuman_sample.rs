//! Build the bundled MakeHuman model: `cargo run --release --example
//! makehuman_sample -- <anny wheel folder or mpfb2 folder> <out.npz>`.
//! Prints the import report (component sizes, joint fit errors) as JSON.

use std::path::PathBuf;

use bodyport::model::bodyfile::{write_model, Precision, WriteOptions};
use bodyport::model::makehuman::{import_with_report, ImportOptions};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [src, dst] = args.as_slice() else {
        anyhow::bail!("usage: makehuman_sample <anny-or-mpfb2-dir> <out.npz>");
    };
    let (model, report) = import_with_report(&PathBuf::from(src), &ImportOptions::default())?;
    let opts = WriteOptions {
        precision: Precision::F32,
    };
    write_model(&model, &PathBuf::from(dst), &opts)?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
