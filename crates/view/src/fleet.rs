//! `run --view`: the bridge between the world-server's frames (a Unix socket in the run's
//! private directory, see `swarm_fleet::view_link`) and the page, and the robot commands
//! the supervisor carries out (speed requests go to the world-server over the same link).

use super::Hub;
use anyhow::{Context, Result};
use std::io::Read;
use std::os::unix::net::UnixListener;
use std::path::Path;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;
use swarm_engine::view_frame::{live_offset, FLAGS_OFFSET, FLAG_PAUSED, HEADER, LIVE_ALIVE, MAGIC};
use swarm_ipc::view_link::WANT;

/// Listen on `path`; once the world-server connects, ask it for a frame whenever a page
/// wants one and publish what it sends (with the supervisor's own knowledge of killed and
/// stopped robots laid over it).
pub fn bridge(hub: Arc<Hub>, path: &Path) -> Result<()> {
    let listener =
        UnixListener::bind(path).with_context(|| format!("binding {}", path.display()))?;
    std::thread::Builder::new()
        .name("view-bridge".into())
        .spawn(move || {
            let Ok((mut rd, _)) = listener.accept() else {
                return;
            };
            let Ok(wr) = rd.try_clone() else { return };
            hub.set_link(wr);
            let h = hub.clone();
            // the pump: one WANT per wanted frame
            let _ = std::thread::Builder::new()
                .name("view-pump".into())
                .spawn(move || loop {
                    h.wait_until_wanted();
                    if !h.watching() || h.paused.load(Ordering::SeqCst) {
                        std::thread::sleep(Duration::from_millis(50));
                        continue;
                    }
                    let seq = h.seq();
                    if h.send_link(&[WANT]).is_err() {
                        return;
                    }
                    h.wait_for_newer(seq, Duration::from_secs(1));
                });
            let mut len = [0u8; 4];
            while rd.read_exact(&mut len).is_ok() {
                let mut f = vec![0u8; u32::from_le_bytes(len) as usize];
                if rd.read_exact(&mut f).is_err() {
                    return;
                }
                if f.len() < HEADER || f[0..4] != MAGIC.to_le_bytes() {
                    continue;
                }
                let n = u32::from_le_bytes([f[4], f[5], f[6], f[7]]) as usize;
                for (i, live) in hub.overrides() {
                    if (i as usize) < n && live != LIVE_ALIVE {
                        f[live_offset(n, i as usize)] = live;
                    }
                }
                if hub.paused.load(Ordering::SeqCst) {
                    f[FLAGS_OFFSET..FLAGS_OFFSET + 4].copy_from_slice(&FLAG_PAUSED.to_le_bytes());
                }
                hub.publish(f);
            }
        })
        .context("starting the view bridge")?;
    Ok(())
}
