//! The transport conformance checks of `can_conformance.rs` on kernel
//! SocketCAN: the interface named by `BPC_VCAN_IFACE` (default `vcan0`). A
//! vcan suite target (`test = false`), run by `ci/vcan.sh`; the host suite
//! runs the same checks on the in-process bus.

#[path = "can_conformance.rs"]
mod can_conformance;

#[tokio::test]
async fn socketcan_conforms() {
    let iface = std::env::var("BPC_VCAN_IFACE").unwrap_or_else(|_| "vcan0".into());
    can_conformance::conformance(&format!("socketcan:{iface}")).await;
}
