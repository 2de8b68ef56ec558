//! The `pixelstage` command.
fn main() -> std::process::ExitCode {
    pixelstage::main_entry()
}
