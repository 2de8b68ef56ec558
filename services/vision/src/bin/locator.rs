//! The locator process (target localisation).
fn main() -> std::process::ExitCode {
    pixelstage_node::service_main(pixelstage_vision::locator::run)
}
