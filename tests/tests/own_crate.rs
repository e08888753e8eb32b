//! The README's "Use minav from your own crate" program is `tests/own_crate/main.rs`, shown
//! there verbatim; here it runs on a small budget, so that the README's program cannot rot.

#[allow(dead_code)]
#[path = "../own_crate/main.rs"]
mod own_crate;

use minav_rl::recipe::Recipe;

const README: &str = include_str!("../../README.md");
const PROGRAM: &str = include_str!("../own_crate/main.rs");

#[test]
fn the_readme_shows_the_program_and_its_dependencies() {
    assert!(
        README.contains(&format!("```rust\n{PROGRAM}```\n")),
        "README.md must show tests/own_crate/main.rs verbatim"
    );
    let toml_block = README.split("```toml\n").nth(1).and_then(|b| b.split("```").next()).expect("a toml block");
    for krate in ["minav-core", "minav-encoders", "minav-rl", "minav-robots"] {
        let used = PROGRAM.contains(&format!("use {}::", krate.replace('-', "_")));
        assert!(used, "the program uses {krate}");
        assert!(toml_block.contains(&format!("{krate} = ")), "the README's [dependencies] name {krate}:\n{toml_block}");
    }
}

#[test]
fn the_readme_program_runs_on_a_small_budget() {
    let recipe = Recipe::quickstart().merged_toml(minav_tests::SMALL_RECIPE).unwrap().settled().unwrap();
    let dir = tempfile::tempdir().unwrap();
    own_crate::run(&recipe, dir.path()).unwrap();
    for made in ["rec/meta.json", "processed/meta.json", "localized/localizer.json", "run/ranking.json"] {
        assert!(dir.path().join(made).is_file(), "{made}");
    }
    let checkpoints = minav_rl::run::checkpoints(&dir.path().join("run")).unwrap();
    assert_eq!(checkpoints.len(), 2);
    // Run again: every stage is kept, and the same policy drives.
    own_crate::run(&recipe, dir.path()).unwrap();
    assert_eq!(minav_rl::run::checkpoints(&dir.path().join("run")).unwrap(), checkpoints);
}
