//! `magtrack-tracker`: see `cli.rs`.

fn main() -> std::process::ExitCode {
    magtrack_tracker::cli::main(std::env::args_os())
}
