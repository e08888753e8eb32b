//! Helpers shared by the minav examples.

/// Runs an example's `main`, printing any error as one line (`error: what: why: cause`) on
/// standard error and exiting with status 1, without a backtrace even when `RUST_BACKTRACE` is set.
pub fn run(main: impl FnOnce() -> anyhow::Result<()>) {
    if let Err(e) = main() {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
