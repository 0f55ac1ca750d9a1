//! `run --view`: the bridge between the world-server's frames (a Unix socket in the run's
//! private directory, see `swarm_fleet::view_link`) and the page, and the robot commands
//! the supervisor carries out (speed, pause, step and what the page shows go to the
//! world-server over the same link).

use super::Hub;
use anyhow::{Context, Result};
use std::io::Read;
use std::os::unix::net::UnixListener;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;
use swarm_engine::view_frame::{
    Layout, DEAD_OFFSET, FLAGS_OFFSET, FLAG_FINISHED, FLAG_HEAT, FLAG_PAUSED, HEADER, LIVE_ALIVE,
    LIVE_DEAD, MAGIC,
};
use swarm_ipc::view_link::{REQUEST, WANT};

/// The layout of a frame from the world-server (`None`: not a frame).
fn layout_of(f: &[u8]) -> Option<Layout> {
    if f.len() < HEADER || f[0..4] != MAGIC.to_le_bytes() {
        return None;
    }
    let u32_at = |o: usize| u32::from_le_bytes([f[o], f[o + 1], f[o + 2], f[o + 3]]) as usize;
    let u16_at = |o: usize| u16::from_le_bytes([f[o], f[o + 1]]) as usize;
    let cells = u16_at(68) * u16_at(70);
    let heat = u32_at(FLAGS_OFFSET) as u32 & FLAG_HEAT != 0;
    let lay = Layout::new(u32_at(64), cells, heat, u32_at(88), u32_at(92));
    (lay.len == f.len()).then_some(lay)
}

/// The trip times a frame carries.
fn trips_of(f: &[u8], lay: &Layout) -> Vec<f32> {
    f[lay.trips..lay.inspect]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

impl Hub {
    /// `run`: a frame from the world-server, with what the supervisor knows and the world
    /// may not yet (killed and stopped robots) laid over it, goes to the page; it is kept
    /// so that a new override shows at once ([`Hub::set_override`]).
    pub fn publish_run_frame(&self, f: Vec<u8>) {
        let Some(lay) = layout_of(&f) else {
            tracing::warn!(bytes = f.len(), "view: not a frame from the world-server");
            return;
        };
        self.add_trips(&trips_of(&f, &lay));
        *self.last_raw.lock().unwrap_or_else(|e| e.into_inner()) = Some(f);
        self.republish();
    }

    /// Publish the world-server's last frame again with the current overrides.
    pub(crate) fn republish(&self) {
        let Some(mut f) = self
            .last_raw
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
        else {
            return;
        };
        let Some(lay) = layout_of(&f) else { return };
        let overrides = self.overrides();
        let mut newly_dead = 0u32;
        for j in 0..lay.m {
            let o = lay.id(j);
            let id = u32::from_le_bytes([f[o], f[o + 1], f[o + 2], f[o + 3]]);
            if let Some(&(_, live)) = overrides.iter().find(|(i, _)| *i == id) {
                let at = lay.live(j);
                if live == LIVE_DEAD && f[at] != LIVE_DEAD {
                    newly_dead += 1;
                }
                if live != LIVE_ALIVE {
                    f[at] = live;
                }
            }
        }
        if newly_dead > 0 {
            let d = &mut f[DEAD_OFFSET..DEAD_OFFSET + 4];
            let dead = u32::from_le_bytes([d[0], d[1], d[2], d[3]]) + newly_dead;
            d.copy_from_slice(&dead.to_le_bytes());
        }
        let mut flags = u32::from_le_bytes([
            f[FLAGS_OFFSET],
            f[FLAGS_OFFSET + 1],
            f[FLAGS_OFFSET + 2],
            f[FLAGS_OFFSET + 3],
        ]);
        if self.paused.load(std::sync::atomic::Ordering::SeqCst) && flags & FLAG_FINISHED == 0 {
            flags |= FLAG_PAUSED;
        }
        f[FLAGS_OFFSET..FLAGS_OFFSET + 4].copy_from_slice(&flags.to_le_bytes());
        self.publish(f);
    }
}

/// Listen on `path`; once the world-server connects, tell it what the page shows and ask it
/// for a frame whenever a page wants one, and publish what it sends (with the supervisor's
/// own knowledge of killed and stopped robots laid over it).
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
            // the pump: what the page shows when it changes, one WANT per wanted frame
            let _ = std::thread::Builder::new()
                .name("view-pump".into())
                .spawn(move || {
                    // the hub's request goes before the first WANT
                    let mut told = u64::MAX;
                    loop {
                        h.wait_until_wanted();
                        if !h.watching() {
                            std::thread::sleep(Duration::from_millis(50));
                            continue;
                        }
                        let (req, asked) = h.request();
                        if asked != told {
                            let mut msg = vec![REQUEST];
                            msg.extend_from_slice(&req.to_bytes());
                            if h.send_link(&msg).is_err() {
                                return;
                            }
                            told = asked;
                        }
                        let seq = h.seq();
                        if h.send_link(&[WANT]).is_err() {
                            return;
                        }
                        h.wait_for_newer(seq, Duration::from_secs(1));
                    }
                });
            let mut len = [0u8; 4];
            while rd.read_exact(&mut len).is_ok() {
                let mut f = vec![0u8; u32::from_le_bytes(len) as usize];
                if rd.read_exact(&mut f).is_err() {
                    return;
                }
                hub.publish_run_frame(f);
            }
        })
        .context("starting the view bridge")?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use swarm_engine::config::Config;
    use swarm_engine::view_frame::{
        decode, FrameEncoder, FrameHead, FrameParts, FrameRobot, ViewRequest,
    };

    fn frame(robots: usize, dead: u32, trips: &[f32]) -> Vec<u8> {
        let head = FrameHead {
            n: robots as u32,
            dead,
            ..FrameHead::default()
        };
        let parts = FrameParts {
            head,
            req: &ViewRequest::default(),
            half: [10.0, 10.0],
            pad: 0.0,
            trips,
        };
        let mut buf = Vec::new();
        let robot = |i: usize| FrameRobot {
            id: i as u32,
            state: swarm_engine::view_frame::STATE_F1,
            ..FrameRobot::default()
        };
        FrameEncoder::default().encode(&parts, robot, |_| String::new(), &mut buf);
        buf
    }

    #[test]
    fn a_fleet_frame_brings_its_trips_and_a_kill_shows_at_once_with_the_dead_count() {
        let cfg = Config::from_toml_str(
            &std::fs::read_to_string(
                swarm_engine::config::workspace_configs_dir().join("symmetric.toml"),
            )
            .expect("the symmetric config"),
            "symmetric.toml",
            &[],
        )
        .expect("a valid config");
        let hub = Hub::new(
            &cfg,
            super::super::Mode::Run,
            super::super::Pacing::Max,
            30.0,
            None,
        )
        .expect("a hub");
        let mut page = hub.subscribe();
        hub.publish_run_frame(frame(4, 0, &[3.0, 5.5]));
        hub.publish_run_frame(frame(4, 0, &[7.0]));
        assert_eq!(hub.trip_count(), 3, "every trip the frames carried");
        let plot: serde_json::Value = serde_json::from_str(&hub.trips_json(2, 8.0)).expect("JSON");
        assert_eq!(
            plot["trips"],
            serde_json::json!([0, 1, 3]),
            "trips by 0, 4 and 8 s"
        );
        // the supervisor kills robot 2: the page's next frame shows it dead and counted
        hub.set_override(2, LIVE_DEAD);
        let (_, f) = page.borrow_and_update().clone().expect("a frame");
        let f = decode(&f).expect("a frame");
        assert_eq!(f.robots[2].live, LIVE_DEAD);
        assert_eq!(f.head.dead, 1);
        // once the world counts it, it is not counted twice
        hub.publish_run_frame({
            let mut g = frame(4, 1, &[]);
            let lay = layout_of(&g).expect("a frame");
            g[lay.live(2)] = LIVE_DEAD;
            g
        });
        let (_, f) = page.borrow_and_update().clone().expect("a frame");
        assert_eq!(decode(&f).expect("a frame").head.dead, 1);
    }
}
