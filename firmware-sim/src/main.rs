//! `firmware-sim`: software- and processor-in-the-loop checks of exported controllers.

fn main() {
    if let Err(e) = firmware_sim::cli::main() {
        eprintln!("error: {e}");
        std::process::exit(e.exit_code());
    }
}
