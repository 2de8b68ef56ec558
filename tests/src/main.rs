//! The whole `pixelstage` program under another name, built for the end-to-end tests.
fn main() -> std::process::ExitCode {
    pixelstage::main_entry()
}
