//! `env-health` built in this package, so its tests get `CARGO_BIN_EXE_hardline-test-health`.

fn main() -> std::process::ExitCode {
    hardline_client::health::run(std::env::args().skip(1))
}
