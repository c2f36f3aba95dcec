//! `env-health`: the container health probe ([`hardline_client::health`]).

fn main() -> std::process::ExitCode {
    hardline_client::health::run(std::env::args().skip(1))
}
