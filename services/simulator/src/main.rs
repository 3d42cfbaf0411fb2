//! `magtrack-simulator`: see `cli.rs`.

fn main() -> std::process::ExitCode {
    magtrack_simulator::cli::main(std::env::args_os())
}
