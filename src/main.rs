//! The `auditrl` command line; everything lives in `auditrl-experiments`.

fn main() -> std::process::ExitCode {
    auditrl_experiments::cli::main()
}
