//! `magtrack-gateway`: see `cli.rs`.

fn main() -> std::process::ExitCode {
    magtrack_gateway::cli::main(std::env::args_os())
}
