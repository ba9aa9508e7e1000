//! A Universal Robots (e-Series) client over the controller's own TCP protocols: the dashboard
//! server (29999, [`Dashboard`]), URScript on the secondary interface (30002) and RTDE
//! (30004). Plain `std::net`, no async runtime, no threads: [`UrDriver`] reads the RTDE stream
//! whenever the arm stage polls it. The wire codecs, the command gate and the typed
//! `[arm.ur]` table ([`aod_stages::ur::UrConfig`]) are pure and live in `aod_stages::ur`.

mod client;
mod dashboard;

pub use client::{ProbeReport, UrDriver};
pub use dashboard::Dashboard;

use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

/// A TCP connection to one of the controller's servers as the client holds it: connected
/// within `timeout`, every read and write bounded by it, Nagle off (each write is one whole
/// command or packet). On failure, what failed (`connect ADDR` or `socket`) and why.
fn connect(addr: SocketAddr, timeout: Duration) -> Result<TcpStream, (String, std::io::Error)> {
    let stream =
        TcpStream::connect_timeout(&addr, timeout).map_err(|e| (format!("connect {addr}"), e))?;
    stream
        .set_read_timeout(Some(timeout))
        .and_then(|_| stream.set_write_timeout(Some(timeout)))
        .and_then(|_| stream.set_nodelay(true))
        .map_err(|e| ("socket".to_string(), e))?;
    Ok(stream)
}
