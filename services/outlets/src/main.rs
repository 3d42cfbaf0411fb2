//! `magtrack-outlets`: see `cli.rs`.

fn main() -> std::process::ExitCode {
    magtrack_outlets::cli::main(std::env::args_os())
}
