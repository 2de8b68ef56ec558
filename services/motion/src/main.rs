//! The motion process.
fn main() -> std::process::ExitCode {
    pixelstage_node::service_main(pixelstage_motion::service::run)
}
