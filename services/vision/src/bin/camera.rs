//! The camera process (frame acquisition).
fn main() -> std::process::ExitCode {
    pixelstage_node::service_main(pixelstage_vision::camera::run)
}
