//! The link's shared key and the daemon's challenge.
//!
//! Every host daemon (`orchestrator host --key FILE`) and the orchestrator (`key = "FILE"` in
//! the hosts file) hold the same secret: a key file of one line of hex (`orchestrator host
//! keygen FILE` writes 32 random bytes), a regular file readable by its owner only (mode
//! 0600 or stricter), never in argv or the environment.
//!
//! ## The challenge
//! zenoh queries are stateless, so every request that makes the daemon do something (the
//! hand-shake, starting a run's agents, handing over their credentials) is bound to a
//! challenge of its own:
//!
//! 1. the client asks for a challenge ([`crate::Ask::Challenge`]); the daemon draws a fresh
//!    32-byte nonce from the OS, notes when it issued it and answers with it;
//! 2. the client sends the request with `HMAC-SHA3-256(key, "request" ‖ nonce ‖ from ‖
//!    request)` ([`crate::Ask::Signed`]);
//! 3. the daemon takes the nonce out of its table (a nonce is good for one answer, right or
//!    wrong), refuses it if it is older than [`CHALLENGE_TTL`] or unknown, compares the MAC
//!    in constant time, and only then acts;
//! 4. it signs its answer the same way (`"reply" ‖ nonce ‖ answer`), so the orchestrator
//!    hands credentials only to a daemon that holds the key.
//!
//! One challenge per request, not a session key: the daemon keeps nothing per peer but the
//! few nonces it issued in the last [`CHALLENGE_TTL`]s (at most [`MAX_OUTSTANDING`]), a
//! replay always finds its nonce used, and a link that reconnects has no session to lose.
//! The cost is one extra round trip per request, a handful per run.
//!
//! HMAC-SHA3-256 comes from the `hmac` and `sha3` crates zenoh already compiles for its own
//! transport (no new crate in the build).

use crate::{BridgeError, Result};
use hmac::{Hmac, Mac};
use sha3::Sha3_256;
use std::collections::VecDeque;
use std::io::Read;
use std::path::Path;
use std::time::{Duration, Instant};

/// Bytes in a nonce.
pub const NONCE_LEN: usize = 32;
/// Bytes in a key `orchestrator host keygen` writes.
pub const KEYGEN_LEN: usize = 32;
/// The shortest key accepted (bytes).
pub const MIN_KEY_LEN: usize = 16;
/// The longest key accepted (bytes).
pub const MAX_KEY_LEN: usize = 1024;
/// How long an issued challenge may be answered.
pub const CHALLENGE_TTL: Duration = Duration::from_secs(30);
/// Issued, unanswered challenges kept at most (the oldest goes first).
pub const MAX_OUTSTANDING: usize = 256;
/// Answered challenges remembered (to name a replay as such).
const MAX_USED: usize = 256;
/// A stale challenge is still named as stale this long after it was issued.
const KEEP_STALE: Duration = Duration::from_secs(300);
/// Domain separation of this protocol's MACs.
const DOMAIN: &[u8] = b"swarm-hostd/v1\0";

type HmacSha3 = Hmac<Sha3_256>;

/// A nonce the daemon issued.
pub type Nonce = [u8; NONCE_LEN];

/// The shared key (its bytes never appear in `Debug`).
#[derive(Clone, PartialEq, Eq)]
pub struct Key(Vec<u8>);

impl std::fmt::Debug for Key {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Key(..)")
    }
}

pub(crate) fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

pub(crate) fn unhex(text: &str) -> Option<Vec<u8>> {
    let text = text.trim();
    if !text.len().is_multiple_of(2) || !text.is_ascii() {
        return None;
    }
    (0..text.len() / 2)
        .map(|i| u8::from_str_radix(&text[2 * i..2 * i + 2], 16).ok())
        .collect()
}

fn urandom(buf: &mut [u8]) -> std::io::Result<()> {
    std::fs::File::open("/dev/urandom")?.read_exact(buf)
}

/// A key file's permission bits that anyone but its owner has.
fn open_to_others(mode: u32) -> bool {
    mode & 0o077 != 0
}

impl Key {
    /// The key of `text`: one line of hex, [`MIN_KEY_LEN`]..=[`MAX_KEY_LEN`] bytes.
    pub fn from_hex(text: &str) -> std::result::Result<Key, String> {
        let line = text.trim();
        if line.is_empty() {
            return Err("it is empty".into());
        }
        if line.lines().count() > 1 {
            return Err("it has more than one line (want one line of hex)".into());
        }
        let bytes = unhex(line).ok_or("it is not one line of hex digits")?;
        if bytes.len() < MIN_KEY_LEN {
            return Err(format!(
                "it holds {} bytes, at least {MIN_KEY_LEN} are needed",
                bytes.len()
            ));
        }
        if bytes.len() > MAX_KEY_LEN {
            return Err(format!(
                "it holds {} bytes, at most {MAX_KEY_LEN} are accepted",
                bytes.len()
            ));
        }
        Ok(Key(bytes))
    }

    /// Reads the key file at `path`: a regular file of mode 0600 (or stricter) holding one
    /// line of hex. The error names the file and, for a file others may read, the fix.
    pub fn load(path: &Path) -> Result<Key> {
        use std::os::unix::fs::PermissionsExt;
        let shown = path.display();
        let io = |what: &str, e: std::io::Error| BridgeError::Io {
            what: format!("{what} key file {shown}"),
            source: e,
        };
        // the checks are on the opened file, not on its name (nothing can swap it in between)
        let mut f = std::fs::File::open(path).map_err(|e| io("opening", e))?;
        let meta = f.metadata().map_err(|e| io("reading", e))?;
        if !meta.is_file() {
            return Err(BridgeError::Config(format!(
                "key file {shown} is not a regular file"
            )));
        }
        let mode = meta.permissions().mode() & 0o7777;
        if open_to_others(mode) {
            return Err(BridgeError::Config(format!(
                "key file {shown} has mode {mode:04o}: a key must be readable by its owner only; \
                 run `chmod 600 {shown}`"
            )));
        }
        let mut text = String::new();
        (&mut f)
            .take(4 * MAX_KEY_LEN as u64)
            .read_to_string(&mut text)
            .map_err(|e| io("reading", e))?;
        Key::from_hex(&text).map_err(|why| BridgeError::Config(format!("key file {shown}: {why}")))
    }

    /// A fresh key of [`KEYGEN_LEN`] bytes from the OS random source.
    pub fn generate() -> std::io::Result<Key> {
        let mut bytes = vec![0u8; KEYGEN_LEN];
        urandom(&mut bytes)?;
        Ok(Key(bytes))
    }

    /// Hex text (what a key file holds).
    pub fn to_hex(&self) -> String {
        hex(&self.0)
    }

    fn mac(&self, kind: &[u8], nonce: &Nonce, parts: &[&[u8]]) -> HmacSha3 {
        // any key length is accepted by HMAC
        let mut m = <HmacSha3 as Mac>::new_from_slice(&self.0).expect("HMAC takes any key");
        m.update(DOMAIN);
        m.update(kind);
        m.update(&[0]);
        m.update(nonce);
        for p in parts {
            // length-prefixed: no two different messages share a MAC input
            m.update(&(p.len() as u64).to_le_bytes());
            m.update(p);
        }
        m
    }

    fn sign(&self, kind: &[u8], nonce: &Nonce, parts: &[&[u8]]) -> String {
        hex(&self.mac(kind, nonce, parts).finalize().into_bytes())
    }

    /// Constant-time check of `mac_hex` (the comparison is `hmac`'s `verify_slice`).
    fn verify(&self, kind: &[u8], nonce: &Nonce, parts: &[&[u8]], mac_hex: &str) -> bool {
        match unhex(mac_hex) {
            Some(tag) => self.mac(kind, nonce, parts).verify_slice(&tag).is_ok(),
            None => false,
        }
    }

    /// The client's answer to challenge `nonce`: the MAC of who asks (`from`) and what
    /// (`body`, the request's exact bytes).
    pub fn sign_request(&self, nonce: &Nonce, from: &str, body: &str) -> String {
        self.sign(b"request", nonce, &[from.as_bytes(), body.as_bytes()])
    }

    /// The daemon's MAC of its answer `body` to the request of challenge `nonce`.
    pub fn sign_reply(&self, nonce: &Nonce, body: &str) -> String {
        self.sign(b"reply", nonce, &[body.as_bytes()])
    }

    /// Whether `mac_hex` is this key's MAC of the answer `body` to challenge `nonce`.
    pub fn verify_reply(&self, nonce: &Nonce, body: &str, mac_hex: &str) -> bool {
        self.verify(b"reply", nonce, &[body.as_bytes()], mac_hex)
    }
}

/// Writes a new key (one line of hex) to `path`, created with mode 0600; an existing file is
/// never overwritten.
pub fn write_new_key(path: &Path) -> Result<()> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let key = Key::generate().map_err(|e| BridgeError::Io {
        what: "reading /dev/urandom".into(),
        source: e,
    })?;
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .map_err(|e| {
            if e.kind() == std::io::ErrorKind::AlreadyExists {
                BridgeError::Config(format!(
                    "{} exists: remove it first to make a new key (every host must then get \
                     the new one)",
                    path.display()
                ))
            } else {
                BridgeError::Io {
                    what: format!("creating key file {}", path.display()),
                    source: e,
                }
            }
        })?;
    writeln!(f, "{}", key.to_hex())
        .and_then(|()| f.sync_all())
        .map_err(|e| BridgeError::Io {
            what: format!("writing key file {}", path.display()),
            source: e,
        })
}

/// Why the daemon refused a request that did not prove the key.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Refusal {
    /// The request carried no MAC at all.
    NoKey,
    /// The MAC is not this host's key's.
    BadMac,
    /// The nonce was already answered once.
    Replayed,
    /// The nonce is older than [`CHALLENGE_TTL`].
    Stale(Duration),
    /// The nonce was never issued here (or was forgotten long ago).
    Unknown,
    /// The request could not be read.
    Unreadable(String),
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Refusal::NoKey => write!(
                f,
                "no key: this host requires one (name its key file in the hosts file, key = \
                 \"FILE\": the same file as the daemon's --key)"
            ),
            Refusal::BadMac => write!(f, "the key does not match this host's --key"),
            Refusal::Replayed => write!(
                f,
                "a replayed answer (its challenge was already answered once)"
            ),
            Refusal::Stale(age) => write!(
                f,
                "a stale answer (its challenge was issued {:.0} s ago, at most {} s \
                 are allowed)",
                age.as_secs_f64(),
                CHALLENGE_TTL.as_secs()
            ),
            Refusal::Unknown => write!(
                f,
                "an answer to a challenge this host never issued (or forgot: did the \
                 daemon restart?)"
            ),
            Refusal::Unreadable(why) => write!(f, "unreadable request: {why}"),
        }
    }
}

/// The daemon's side: the challenges it issued, and the count of what it refused.
pub struct Gate {
    key: Key,
    issued: VecDeque<(Nonce, Instant)>,
    used: VecDeque<Nonce>,
    refused: u64,
    admitted: u64,
}

impl Gate {
    /// A gate that admits requests signed with `key`.
    pub fn new(key: Key) -> Gate {
        Gate {
            key,
            issued: VecDeque::new(),
            used: VecDeque::new(),
            refused: 0,
            admitted: 0,
        }
    }

    /// A fresh challenge, issued at `now`.
    pub fn challenge(&mut self, now: Instant) -> Result<Nonce> {
        let mut nonce = [0u8; NONCE_LEN];
        urandom(&mut nonce).map_err(|e| BridgeError::Io {
            what: "reading /dev/urandom".into(),
            source: e,
        })?;
        self.issued
            .retain(|(_, at)| now.saturating_duration_since(*at) <= KEEP_STALE);
        while self.issued.len() >= MAX_OUTSTANDING {
            self.issued.pop_front();
        }
        self.issued.push_back((nonce, now));
        Ok(nonce)
    }

    /// Admits the request `body` from `from` answering challenge `nonce_hex` with `mac_hex`
    /// at `now`, or says why not (and counts it). The challenge is used up either way.
    pub fn admit(
        &mut self,
        nonce_hex: &str,
        from: &str,
        body: &str,
        mac_hex: &str,
        now: Instant,
    ) -> std::result::Result<Nonce, Refusal> {
        let verdict = self.check(nonce_hex, from, body, mac_hex, now);
        match &verdict {
            Ok(_) => self.admitted += 1,
            Err(_) => self.refused += 1,
        }
        verdict
    }

    fn check(
        &mut self,
        nonce_hex: &str,
        from: &str,
        body: &str,
        mac_hex: &str,
        now: Instant,
    ) -> std::result::Result<Nonce, Refusal> {
        let nonce: Nonce = unhex(nonce_hex)
            .and_then(|v| v.try_into().ok())
            .ok_or_else(|| Refusal::Unreadable("the challenge is not 32 bytes of hex".into()))?;
        let Some(i) = self.issued.iter().position(|(n, _)| *n == nonce) else {
            return Err(if self.used.contains(&nonce) {
                Refusal::Replayed
            } else {
                Refusal::Unknown
            });
        };
        let (_, at) = self.issued.remove(i).expect("found above");
        if self.used.len() >= MAX_USED {
            self.used.pop_front();
        }
        self.used.push_back(nonce);
        let age = now.saturating_duration_since(at);
        if age > CHALLENGE_TTL {
            return Err(Refusal::Stale(age));
        }
        if !self.key.verify(
            b"request",
            &nonce,
            &[from.as_bytes(), body.as_bytes()],
            mac_hex,
        ) {
            return Err(Refusal::BadMac);
        }
        Ok(nonce)
    }

    /// Counts a refusal decided elsewhere (a request without a key, an unreadable one).
    pub fn count_refusal(&mut self) {
        self.refused += 1;
    }

    /// Requests refused so far for not proving the key.
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// Requests admitted so far.
    pub fn admitted(&self) -> u64 {
        self.admitted
    }

    /// The MAC of the daemon's answer `body` to the request of challenge `nonce`.
    pub fn sign_reply(&self, nonce: &Nonce, body: &str) -> String {
        self.key.sign_reply(nonce, body)
    }
}

/// Parses a nonce's hex text (the client's side of a challenge).
pub fn parse_nonce(text: &str) -> Option<Nonce> {
    unhex(text).and_then(|v| v.try_into().ok())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    fn key(byte: u8) -> Key {
        Key(vec![byte; 32])
    }

    fn answer(gate: &mut Gate, signer: &Key, body: &str, now: Instant) -> (String, String) {
        let nonce = gate.challenge(now).unwrap();
        (hex(&nonce), signer.sign_request(&nonce, "test", body))
    }

    #[test]
    fn the_right_key_is_admitted_and_its_reply_verifies() {
        let k = key(1);
        let mut gate = Gate::new(k.clone());
        let now = Instant::now();
        let (n, mac) = answer(&mut gate, &k, "{\"Hello\":1}", now);
        let nonce = gate.admit(&n, "test", "{\"Hello\":1}", &mac, now).unwrap();
        let reply_mac = gate.sign_reply(&nonce, "ok");
        assert!(k.verify_reply(&nonce, "ok", &reply_mac));
        assert!(
            !k.verify_reply(&nonce, "ok!", &reply_mac),
            "a changed reply"
        );
        assert!(
            !key(2).verify_reply(&nonce, "ok", &reply_mac),
            "another key"
        );
        assert_eq!((gate.admitted(), gate.refused()), (1, 0));
    }

    #[test]
    fn a_wrong_key_is_refused_and_counted() {
        let mut gate = Gate::new(key(1));
        let now = Instant::now();
        let (n, mac) = answer(&mut gate, &key(2), "start", now);
        assert_eq!(
            gate.admit(&n, "test", "start", &mac, now),
            Err(Refusal::BadMac)
        );
        assert_eq!(gate.refused(), 1);
        assert!(Refusal::BadMac.to_string().contains("key does not match"));
    }

    #[test]
    fn a_changed_request_or_claim_is_refused() {
        let k = key(1);
        let mut gate = Gate::new(k.clone());
        let now = Instant::now();
        let (n, mac) = answer(&mut gate, &k, "start 15 agents", now);
        assert_eq!(
            gate.admit(&n, "test", "start 999 agents", &mac, now),
            Err(Refusal::BadMac)
        );
        let (n, mac) = answer(&mut gate, &k, "start", now);
        assert_eq!(
            gate.admit(&n, "someone else", "start", &mac, now),
            Err(Refusal::BadMac)
        );
        let (n, _) = answer(&mut gate, &k, "start", now);
        assert_eq!(
            gate.admit(&n, "test", "start", "not hex", now),
            Err(Refusal::BadMac)
        );
        assert_eq!(gate.refused(), 3);
    }

    #[test]
    fn a_replayed_answer_is_refused() {
        let k = key(1);
        let mut gate = Gate::new(k.clone());
        let now = Instant::now();
        let (n, mac) = answer(&mut gate, &k, "start", now);
        assert!(gate.admit(&n, "test", "start", &mac, now).is_ok());
        assert_eq!(
            gate.admit(&n, "test", "start", &mac, now),
            Err(Refusal::Replayed)
        );
        // a wrong answer uses the challenge up too: no second try on it
        let (n, mac) = answer(&mut gate, &key(9), "start", now);
        assert_eq!(
            gate.admit(&n, "test", "start", &mac, now),
            Err(Refusal::BadMac)
        );
        let right = k.sign_request(&parse_nonce(&n).unwrap(), "test", "start");
        assert_eq!(
            gate.admit(&n, "test", "start", &right, now),
            Err(Refusal::Replayed)
        );
        assert_eq!((gate.admitted(), gate.refused()), (1, 3));
    }

    #[test]
    fn a_stale_answer_is_refused() {
        let k = key(1);
        let mut gate = Gate::new(k.clone());
        let t0 = Instant::now();
        let (n, mac) = answer(&mut gate, &k, "start", t0);
        let late = t0 + CHALLENGE_TTL + Duration::from_secs(1);
        let e = gate.admit(&n, "test", "start", &mac, late).unwrap_err();
        assert!(matches!(e, Refusal::Stale(_)), "{e:?}");
        assert!(e.to_string().contains("stale"), "{e}");
        // just in time is fine
        let (n, mac) = answer(&mut gate, &k, "start", t0);
        assert!(gate
            .admit(&n, "test", "start", &mac, t0 + CHALLENGE_TTL)
            .is_ok());
    }

    #[test]
    fn an_answer_to_a_challenge_never_issued_is_refused() {
        let k = key(1);
        let mut gate = Gate::new(k.clone());
        let mut other = Gate::new(k.clone());
        let now = Instant::now();
        let (n, mac) = answer(&mut other, &k, "start", now);
        assert_eq!(
            gate.admit(&n, "test", "start", &mac, now),
            Err(Refusal::Unknown)
        );
        assert!(matches!(
            gate.admit("zz", "test", "start", &mac, now),
            Err(Refusal::Unreadable(_))
        ));
        assert_eq!(gate.refused(), 2);
    }

    #[test]
    fn the_oldest_challenges_go_when_too_many_are_open() {
        let k = key(1);
        let mut gate = Gate::new(k.clone());
        let now = Instant::now();
        let (first, mac) = answer(&mut gate, &k, "x", now);
        for _ in 0..MAX_OUTSTANDING {
            gate.challenge(now).unwrap();
        }
        assert_eq!(gate.issued.len(), MAX_OUTSTANDING);
        assert_eq!(
            gate.admit(&first, "test", "x", &mac, now),
            Err(Refusal::Unknown)
        );
    }

    #[test]
    fn key_text_is_one_line_of_enough_hex() {
        assert!(Key::from_hex(&format!("{}\n", "ab".repeat(32))).is_ok());
        assert!(Key::from_hex(&"ab".repeat(16)).is_ok());
        for (text, want) in [
            ("", "empty"),
            ("\n", "empty"),
            ("abcd", "at least 16"),
            (&"zz".repeat(32), "hex"),
            (&format!("{0}\n{0}", "ab".repeat(32)), "more than one line"),
            (&"ab".repeat(MAX_KEY_LEN + 1), "at most"),
        ] {
            let e = Key::from_hex(text).unwrap_err();
            assert!(e.contains(want), "{text:?}: {e}");
        }
    }

    fn scratch(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("swarm-auth-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_key_file_others_can_read_is_refused_with_the_fix() {
        let d = scratch("mode");
        let p = d.join("swarm.key");
        std::fs::write(&p, format!("{}\n", "ab".repeat(32))).unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o644)).unwrap();
        let e = Key::load(&p).unwrap_err().to_string();
        assert!(e.contains(&p.display().to_string()), "{e}");
        assert!(e.contains("mode 0644"), "{e}");
        assert!(e.contains(&format!("chmod 600 {}", p.display())), "{e}");
        for mode in [0o640, 0o604, 0o620] {
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
            assert!(Key::load(&p).is_err(), "mode {mode:o}");
        }
        for mode in [0o600, 0o400] {
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
            assert!(Key::load(&p).is_ok(), "mode {mode:o}");
        }
        let e = Key::load(&d).unwrap_err().to_string();
        assert!(e.contains("not a regular file"), "{e}");
        let e = format!(
            "{:#}",
            anyhow::Error::from(Key::load(&d.join("none")).unwrap_err())
        );
        assert!(e.contains("none"), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn keygen_writes_a_private_key_once() {
        let d = scratch("keygen");
        let p = d.join("swarm.key");
        write_new_key(&p).unwrap();
        let mode = std::fs::metadata(&p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600);
        let text = std::fs::read_to_string(&p).unwrap();
        assert_eq!(text.trim().len(), 2 * KEYGEN_LEN);
        let k = Key::load(&p).unwrap();
        assert_eq!(k.to_hex(), text.trim());
        assert_eq!(format!("{k:?}"), "Key(..)", "the key never shows in Debug");
        let e = write_new_key(&p).unwrap_err().to_string();
        assert!(e.contains("exists"), "{e}");
        assert_eq!(
            std::fs::read_to_string(&p).unwrap(),
            text,
            "not overwritten"
        );
        std::fs::remove_dir_all(&d).unwrap();
    }
}
