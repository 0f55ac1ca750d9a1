//! Only the agents the orchestrator spawned: slot credentials.
//!
//! The orchestrator draws a per-run [`RunSecret`] and hands it to the world-server over a pipe
//! (never argv or the environment, which other processes can read in `/proc`). For every
//! agent process it spawns it computes a [`Credential`] — `(pid, generation, proof)` with
//! `proof = HMAC-SHA1(secret, run ‖ slot ‖ generation ‖ pid)` — and hands it to that process
//! over its own pipe. The agent sends it in its HELLO ([`crate::wire::HelloWire`]); the world
//! ([`WorldTransport::require_credentials`](crate::WorldTransport::require_credentials))
//! admits a HELLO only with a correct proof and a generation newer than the slot's current
//! one, binds the slot to the uplink publisher that sent it and to the proven pid, and ignores
//! (and counts) everything else on the slot's services. A respawn is the next generation of
//! the slot and takes it over; a replayed or forged HELLO is refused.

use std::io::Read;

use crate::domain::RunId;
use crate::wire::HelloWire;

/// Length of the run secret in bytes.
pub const SECRET_LEN: usize = 32;

/// The per-run secret shared by the orchestrator and the world-server only.
#[derive(Clone, PartialEq, Eq)]
pub struct RunSecret([u8; SECRET_LEN]);

impl std::fmt::Debug for RunSecret {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("RunSecret(..)")
    }
}

/// A slot credential: what one agent process proves in its HELLO.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Credential {
    /// The process the orchestrator spawned for the slot.
    pub pid: u32,
    /// 0 for the slot's first process, +1 per respawn.
    pub generation: u32,
    /// `HMAC-SHA1(secret, run ‖ slot ‖ generation ‖ pid)`.
    pub proof: [u8; 20],
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex<const N: usize>(text: &str) -> Option<[u8; N]> {
    let text = text.trim();
    if text.len() != 2 * N || !text.is_ascii() {
        return None;
    }
    let mut out = [0u8; N];
    for (i, o) in out.iter_mut().enumerate() {
        *o = u8::from_str_radix(&text[2 * i..2 * i + 2], 16).ok()?;
    }
    Some(out)
}

fn hmac_sha1(key: &[u8; SECRET_LEN], msg: &[u8]) -> [u8; 20] {
    // RFC 2104 with a 64-byte block; the key is shorter than a block, so it is zero-padded.
    let mut ipad = [0x36u8; 64];
    let mut opad = [0x5cu8; 64];
    for (i, k) in key.iter().enumerate() {
        ipad[i] ^= k;
        opad[i] ^= k;
    }
    let mut inner = sha1_smol::Sha1::new();
    inner.update(&ipad);
    inner.update(msg);
    let mut outer = sha1_smol::Sha1::new();
    outer.update(&opad);
    outer.update(&inner.digest().bytes());
    outer.digest().bytes()
}

impl RunSecret {
    /// A fresh secret from the OS random source (`/dev/urandom`). It only authenticates
    /// processes: it affects no result of a run, so it need not (and must not) come from the
    /// run's seeded generators.
    pub fn generate() -> std::io::Result<RunSecret> {
        let mut bytes = [0u8; SECRET_LEN];
        std::fs::File::open("/dev/urandom")?.read_exact(&mut bytes)?;
        Ok(RunSecret(bytes))
    }

    /// Hex text (for the pipe to the world-server).
    pub fn to_hex(&self) -> String {
        hex(&self.0)
    }

    /// Parses [`RunSecret::to_hex`]'s text.
    pub fn from_hex(text: &str) -> Option<RunSecret> {
        unhex::<SECRET_LEN>(text).map(RunSecret)
    }

    fn proof(&self, run: &RunId, slot: usize, generation: u32, pid: u32) -> [u8; 20] {
        let mut msg = Vec::with_capacity(48);
        msg.extend_from_slice(b"swarm-hello/v1\0");
        msg.extend_from_slice(run.as_str().as_bytes());
        msg.push(0);
        msg.extend_from_slice(&(slot as u64).to_le_bytes());
        msg.extend_from_slice(&generation.to_le_bytes());
        msg.extend_from_slice(&pid.to_le_bytes());
        hmac_sha1(&self.0, &msg)
    }

    /// The credential of process `pid` as generation `generation` of slot `slot`.
    pub fn credential(&self, run: &RunId, slot: usize, generation: u32, pid: u32) -> Credential {
        Credential {
            pid,
            generation,
            proof: self.proof(run, slot, generation, pid),
        }
    }

    /// Whether `hello` carries a correct proof for `slot` (constant-time comparison).
    pub fn verify(&self, run: &RunId, slot: usize, hello: &HelloWire) -> bool {
        let want = self.proof(run, slot, hello.generation, hello.pid);
        want.iter()
            .zip(hello.proof.iter())
            .fold(0u8, |acc, (a, b)| acc | (a ^ b))
            == 0
    }
}

impl Credential {
    /// One line of text: `<generation> <pid> <proof hex>`.
    pub fn to_line(&self) -> String {
        format!("{} {} {}", self.generation, self.pid, hex(&self.proof))
    }

    /// Parses [`Credential::to_line`]'s text.
    pub fn from_line(line: &str) -> Option<Credential> {
        let mut it = line.split_whitespace();
        let generation = it.next()?.parse().ok()?;
        let pid = it.next()?.parse().ok()?;
        let proof = unhex::<20>(it.next()?)?;
        it.next().is_none().then_some(Credential {
            pid,
            generation,
            proof,
        })
    }

    /// The HELLO claim.
    pub fn hello(&self) -> HelloWire {
        HelloWire {
            pid: self.pid,
            generation: self.generation,
            proof: self.proof,
            _pad: [0; 4],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run() -> RunId {
        RunId::new("abc123").unwrap()
    }

    #[test]
    fn a_credential_proves_only_its_own_slot_generation_and_pid() {
        let s = RunSecret::generate().unwrap();
        let c = s.credential(&run(), 7, 2, 4242);
        assert!(s.verify(&run(), 7, &c.hello()));
        assert!(!s.verify(&run(), 8, &c.hello()), "another slot");
        let mut h = c.hello();
        h.generation = 3;
        assert!(!s.verify(&run(), 7, &h), "another generation");
        let mut h = c.hello();
        h.pid = 4243;
        assert!(!s.verify(&run(), 7, &h), "another pid");
        assert!(!s.verify(&RunId::new("abc124").unwrap(), 7, &c.hello()));
        let other = RunSecret::generate().unwrap();
        assert!(!other.verify(&run(), 7, &c.hello()), "another secret");
        assert!(!s.verify(&run(), 7, &HelloWire::default()), "no proof");
    }

    #[test]
    fn secrets_and_credentials_survive_their_text_form() {
        let s = RunSecret::generate().unwrap();
        assert_eq!(RunSecret::from_hex(&s.to_hex()), Some(s.clone()));
        assert_eq!(RunSecret::from_hex("zz"), None);
        let c = s.credential(&run(), 1, 0, 99);
        assert_eq!(Credential::from_line(&c.to_line()), Some(c));
        assert_eq!(Credential::from_line("0 99"), None);
        assert_eq!(Credential::from_line(&(c.to_line() + " x")), None);
    }

    #[test]
    fn hmac_sha1_matches_rfc_2202_test_case_1() {
        // RFC 2202 case 1 uses a 20-byte key of 0x0b: pad it into our 32-byte key type
        // (trailing zeros change nothing: HMAC zero-pads keys to the block size).
        let mut key = [0u8; SECRET_LEN];
        key[..20].copy_from_slice(&[0x0b; 20]);
        assert_eq!(
            hex(&hmac_sha1(&key, b"Hi There")),
            "b617318655057264e28bc0b6fb378c8ef146be00"
        );
    }
}
