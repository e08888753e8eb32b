//! The figures committed in `docs/figures/` are what `docs/figures/figures.toml` draws, and
//! `docs/results.md` shows every one of them.

use std::path::{Path, PathBuf};

use minav_examples::figures;

fn docs() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs")
}

fn drawn() -> Vec<(String, minav_core::RgbImage)> {
    figures::render(&figures::load(&docs().join("figures/figures.toml")).unwrap()).unwrap()
}

#[test]
fn the_committed_figures_are_what_the_numbers_draw() {
    for (file, image) in drawn() {
        let path = docs().join("figures").join(&file);
        let committed = minav_examples::read_image(&path)
            .unwrap_or_else(|e| panic!("{e:#}: run `cargo run --release -p minav-examples --example figures`"));
        assert!(
            committed == image,
            "docs/figures/{file} is not what figures.toml draws: run `cargo run --release -p minav-examples --example figures` and commit it"
        );
    }
}

#[test]
fn results_show_every_figure_and_no_other_png_lies_beside_them() {
    let results = std::fs::read_to_string(docs().join("results.md")).unwrap();
    let files: Vec<String> = drawn().into_iter().map(|(f, _)| f).collect();
    for file in &files {
        assert!(results.contains(&format!("](figures/{file})")), "docs/results.md does not show figures/{file}");
    }
    for entry in std::fs::read_dir(docs().join("figures")).unwrap() {
        let name = entry.unwrap().file_name().to_string_lossy().into_owned();
        assert!(
            !name.ends_with(".png") || files.contains(&name),
            "docs/figures/{name} is drawn by no figure of figures.toml"
        );
    }
}

#[test]
fn a_bad_figures_file_is_refused_naming_what() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("f.toml");
    let line = |file: &str, y: &str| {
        format!(
            "[[lines]]\nfile = \"{file}\"\nsource = \"s\"\n[lines.chart]\ntitle = \"t\"\n\
             [[lines.chart.series]]\nname = \"n\"\nx = [1, 2]\ny = {y}\ncolor = [0, 0, 0]\n"
        )
    };
    let err = |text: String| {
        std::fs::write(&path, text).unwrap();
        match figures::load(&path) {
            Ok(f) => format!("{:#}", figures::render(&f).unwrap_err()),
            Err(e) => format!("{e:#}"),
        }
    };
    std::fs::write(&path, line("a.png", "[1, 2]")).unwrap();
    assert_eq!(figures::render(&figures::load(&path).unwrap()).unwrap().len(), 1);
    assert!(err(line("a.png", "[1]")).contains("figure a.png"), "{}", err(line("a.png", "[1]")));
    assert!(err(line("../a.png", "[1, 2]")).contains("plain name"));
    assert!(err(line("a.svg", "[1, 2]")).contains("ending in .png"));
    assert!(err(line("a.png", "[1, 2]") + &line("a.png", "[1, 2]")).contains("twice"));
    assert!(err(line("a.png", "[1, 2]").replace("title", "titel")).contains("f.toml"));
}
