//! `magtrack-acquisition`: see `cli.rs`.

fn main() -> std::process::ExitCode {
    magtrack_acquisition::cli::main(std::env::args_os())
}
