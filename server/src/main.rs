//! `env-server`: serves hardline environments over gRPC and HTTP JSON (see `cli.rs`).

fn main() -> anyhow::Result<()> {
    hardline_server::cli::run()
}
