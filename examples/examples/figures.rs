//! Draws the figures of `docs/results.md` from the numbers in `docs/figures/figures.toml`.
//!
//! ```text
//! cargo run --release -p minav-examples --example figures
//! cargo run --release -p minav-examples --example figures -- --data my-figures.toml --out plots/
//! ```
//!
//! Each figure of the file (a line chart, scatter or bar chart, `minav_rl::plot`) is written as
//! `OUT/<file>`, by default beside the figures file. After changing a number there, run it and
//! commit the PNGs: `cargo test` checks the committed figures are what the numbers draw, and
//! that each number drawn is written in the `docs/results.md` sections the figure's `source`
//! names (`minav_examples::figures::unsourced`); this example warns of any that are not
//! (`--results PAGE` for another page).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use minav_examples::figures;

#[derive(Parser, Debug)]
#[command(about = "Draw the results' figures from their numbers")]
struct Args {
    /// The figures file.
    #[arg(long, default_value = "docs/figures/figures.toml")]
    data: PathBuf,
    /// Where the PNGs go (default: the figures file's directory).
    #[arg(long)]
    out: Option<PathBuf>,
    /// The page whose sections the figures' `source` names: every number drawn that those
    /// sections do not write, or a source that names no section, is a warning (the figures are
    /// drawn all the same).
    #[arg(long, default_value = "docs/results.md")]
    results: PathBuf,
}

fn main() {
    minav_examples::run(|| real_main(Args::parse()));
}

fn real_main(args: Args) -> Result<()> {
    let loaded = figures::load(&args.data)?;
    let drawn = figures::render(&loaded)?;
    let out = args.out.unwrap_or_else(|| args.data.parent().map(PathBuf::from).unwrap_or_default());
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    for (file, image) in &drawn {
        let path = out.join(file);
        minav_examples::write_png(&path, image)?;
        println!("{}", path.display());
    }
    let page = args.results.display();
    let checked = std::fs::read_to_string(&args.results)
        .map_err(anyhow::Error::from)
        .and_then(|text| figures::unsourced(&loaded, &text));
    match checked {
        Ok(missing) => {
            for number in &missing {
                eprintln!("warning: {number}: not written in its source sections of {page}");
            }
        }
        Err(e) => eprintln!("warning: {page}: {e:#}; the numbers were not checked against it"),
    }
    Ok(())
}
