//! The figures committed in `docs/figures/` are what `docs/figures/figures.toml` draws,
//! `docs/results.md` shows every one of them, and writes every number they draw.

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
    // A series written under a bar chart would join the last line chart: refused, by line.
    let bars = "[[bars]]\nfile = \"b.png\"\nsource = \"s\"\n[bars.chart]\ntitle = \"t\"\ngroups = [\"g\"]\n\
                [[bars.chart.series]]\nname = \"s\"\nvalues = [1.0]\ncolor = [0, 0, 0]\n";
    std::fs::write(&path, line("a.png", "[1, 2]") + bars).unwrap();
    assert_eq!(figures::render(&figures::load(&path).unwrap()).unwrap().len(), 2);
    let stray = "[[lines.chart.series]]\nname = \"m\"\nx = [1, 2]\ny = [3, 4]\ncolor = [0, 0, 0]\n";
    let e = err(line("a.png", "[1, 2]") + bars + stray);
    assert!(
        e.contains("f.toml") && e.contains("line 21: [[lines.chart.series]]") && e.contains("under a [[bars]] figure"),
        "{e}"
    );
    assert!(err(stray.to_owned()).contains("under no figure"));
}

#[test]
fn every_number_a_figure_draws_is_written_in_its_source_section() {
    let results = std::fs::read_to_string(docs().join("results.md")).unwrap();
    let figures = figures::load(&docs().join("figures/figures.toml")).unwrap();
    let missing = figures::unsourced(&figures, &results).unwrap();
    assert!(
        missing.is_empty(),
        "figures.toml draws numbers that docs/results.md does not write in the figure's source sections:\n{}",
        missing.join("\n")
    );
}

#[test]
fn sources_name_sections_and_numbers_are_read_as_written() {
    assert_eq!(figures::numbers_in("53.0/14.5%, 3,088 s, 15k; 0.3694. 7."), [53.0, 14.5, 3.0, 88.0, 15.0, 0.3694, 7.0]);
    let page = "# Page\n\n## Noise (pink and white)\n\n| a | 6.0 / 2.5% |\n\n```sh\n# not a heading 9.5\n```\n\
                9.5\n\n### Budget\n\n1.5 and 0.25\n\n## Other\n\n4.0\n";
    let sections = figures::source_sections("Noise; Budget (a remark; with a semicolon)", page).unwrap();
    assert_eq!(sections.len(), 2);
    assert!(sections[0].starts_with("## Noise") && sections[0].contains("9.5") && !sections[0].contains("1.5"));
    assert!(sections[1].starts_with("### Budget") && !sections[1].contains("4.0"));
    let e = format!("{:#}", figures::source_sections("Noise; Missing", page).unwrap_err());
    assert!(e.contains("\"Missing\""), "{e}");

    let line = |y: &str, x: &str| {
        format!(
            "[[lines]]\nfile = \"a.png\"\nsource = \"Budget\"\n[lines.chart]\ntitle = \"t\"\n\
             [[lines.chart.series]]\nname = \"n\"\nx = {x}\ny = {y}\ncolor = [0, 0, 0]\n"
        )
    };
    let unsourced = |text: String| {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("f.toml");
        std::fs::write(&path, text).unwrap();
        figures::unsourced(&figures::load(&path).unwrap(), page)
    };
    // Whole-number x are not looked for; fractional ones are, as every y is.
    assert!(unsourced(line("[1.5, 0.25]", "[15000, 30000]")).unwrap().is_empty());
    assert_eq!(unsourced(line("[1.5, 4.0]", "[1, 2]")).unwrap(), ["a.png: n: 4"]);
    assert_eq!(unsourced(line("[1.5, 1.5]", "[0.25, 0.5]")).unwrap(), ["a.png: n: 0.5"]);
    let bars = "[[bars]]\nfile = \"b.png\"\nsource = \"Noise\"\n[bars.chart]\ntitle = \"t\"\ngroups = [\"g\", \"h\"]\n\
                [[bars.chart.series]]\nname = \"s\"\nvalues = [6.0, 9.5]\nerrors = [2.5, 0.1]\ncolor = [0, 0, 0]\n";
    assert_eq!(unsourced(bars.to_owned()).unwrap(), ["b.png: s: 0.1"]);
    let e = format!("{:#}", unsourced(line("[1.5, 1.5]", "[1, 2]").replace("Budget", "Nowhere")).unwrap_err());
    assert!(e.contains("figure a.png") && e.contains("Nowhere"), "{e}");
}
