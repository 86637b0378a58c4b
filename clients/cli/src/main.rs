//! `panoptes`: the command-line client of the panoptes daemon.

use clap::Parser;

fn main() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        // iceoryx2 warns on every start that it found no config file; that is the normal case.
        // The live view logs its clients, channels and per-client rates at info.
        .unwrap_or_else(|_| {
            tracing_subscriber::EnvFilter::new(
                "warn,iceoryx2_bb_loggers=error,panoptes_cli::view=info",
            )
        });
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
    let cli = panoptes_cli::Cli::parse();
    std::process::exit(panoptes_cli::run(&cli));
}
