//! `env-server` for the tests of this crate (see Cargo.toml).

fn main() -> anyhow::Result<()> {
    hardline_server::cli::run()
}
