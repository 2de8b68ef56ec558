//! The supervisor process.
fn main() -> std::process::ExitCode {
    pixelstage_node::service_main(pixelstage_supervisor::service::run)
}
