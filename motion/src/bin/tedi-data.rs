//! `tedi-data`: data preparation for TEDi (`dataset`, `summary`, `roundtrip`, `render`,
//! `contact-stats`) without the training stack; `tedi-weights` offers the same commands.

use clap::Parser;

#[derive(Parser)]
#[command(
    name = "tedi-data",
    version,
    about = "TEDi data preparation: dataset files, summaries, round trips, filmstrips"
)]
struct Cli {
    #[command(subcommand)]
    command: tedi_motion::prep::DataCommand,
}

fn main() {
    tedi_motion::stdout::exit_quietly_when_stdout_closes();
    if let Err(e) = tedi_motion::prep::run(Cli::parse().command) {
        eprintln!("error: {e:#}");
        std::process::exit(1);
    }
}
