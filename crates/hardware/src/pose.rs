//! The tracker's UDP pose stream: what any tracking system (OptiTrack, a camera with markers,
//! the emulator) sends the gateway. One datagram carries one tracking frame (or part of one
//! when a frame holds more than [`MAX_RECORDS`] robots); all numbers little-endian:
//!
//! | bytes | field |
//! |---|---|
//! | 0–3 | magic `E3PS` (0x45 0x33 0x50 0x53) |
//! | 4–5 | format version, u16 = 1 |
//! | 6–7 | record count `k`, u16 (1 ..= 52) |
//! | 8–15 | frame time, f64 seconds on the tracker's clock |
//! | 16 + 28·r … | record `r`: robot id u32 (its radio address), x f64 (m), y f64 (m), θ f64 (rad, counter-clockwise from +x) |
//!
//! Positions are in the arena frame of the run configuration (origin at the arena centre).
//! A datagram of any other length, magic or version, or with a non-finite number, is
//! rejected whole (and counted).

/// Magic bytes of a pose datagram.
pub const MAGIC: [u8; 4] = *b"E3PS";
/// The format version this code reads and writes.
pub const VERSION: u16 = 1;
/// Header size in bytes.
pub const HEADER: usize = 16;
/// Bytes per record.
pub const RECORD: usize = 28;
/// Records per datagram (fits a 1500-byte Ethernet MTU).
pub const MAX_RECORDS: usize = 52;

/// One tracked robot in one frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseRecord {
    /// The robot's id (its radio address).
    pub id: u32,
    /// x coordinate in the arena frame (m).
    pub x: f64,
    /// y coordinate in the arena frame (m).
    pub y: f64,
    /// Heading θ (rad, counter-clockwise from +x).
    pub theta: f64,
}

/// Why a datagram was rejected.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum PoseError {
    /// Its length (in bytes) does not match its record count.
    #[error("pose datagram of {0} bytes does not match its record count")]
    Length(usize),
    /// It does not start with the `E3PS` magic.
    #[error("pose datagram without the E3PS magic")]
    Magic,
    /// It has another format version (the one found).
    #[error("pose datagram of version {0} (expected 1)")]
    Version(u16),
    /// A number in it is not finite.
    #[error("pose datagram with a non-finite number")]
    NotFinite,
}

/// Encode one datagram (`records.len()` ≤ [`MAX_RECORDS`]; extra records are not written).
pub fn encode(time: f64, records: &[PoseRecord]) -> Vec<u8> {
    let records = &records[..records.len().min(MAX_RECORDS)];
    let mut b = Vec::with_capacity(HEADER + RECORD * records.len());
    b.extend_from_slice(&MAGIC);
    b.extend_from_slice(&VERSION.to_le_bytes());
    b.extend_from_slice(&(records.len() as u16).to_le_bytes());
    b.extend_from_slice(&time.to_le_bytes());
    for r in records {
        b.extend_from_slice(&r.id.to_le_bytes());
        b.extend_from_slice(&r.x.to_le_bytes());
        b.extend_from_slice(&r.y.to_le_bytes());
        b.extend_from_slice(&r.theta.to_le_bytes());
    }
    b
}

fn f64_at(b: &[u8], o: usize) -> f64 {
    let mut a = [0u8; 8];
    a.copy_from_slice(&b[o..o + 8]);
    f64::from_le_bytes(a)
}

/// Decode one datagram into `(frame time, records)`.
pub fn decode(b: &[u8], out: &mut Vec<PoseRecord>) -> Result<f64, PoseError> {
    out.clear();
    if b.len() < HEADER {
        return Err(PoseError::Length(b.len()));
    }
    if b[0..4] != MAGIC {
        return Err(PoseError::Magic);
    }
    let version = u16::from_le_bytes([b[4], b[5]]);
    if version != VERSION {
        return Err(PoseError::Version(version));
    }
    let k = u16::from_le_bytes([b[6], b[7]]) as usize;
    if k == 0 || k > MAX_RECORDS || b.len() != HEADER + RECORD * k {
        return Err(PoseError::Length(b.len()));
    }
    let time = f64_at(b, 8);
    for r in 0..k {
        let o = HEADER + RECORD * r;
        let rec = PoseRecord {
            id: u32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]),
            x: f64_at(b, o + 4),
            y: f64_at(b, o + 12),
            theta: f64_at(b, o + 20),
        };
        out.push(rec);
    }
    if !time.is_finite()
        || out
            .iter()
            .any(|r| !(r.x.is_finite() && r.y.is_finite() && r.theta.is_finite()))
    {
        out.clear();
        return Err(PoseError::NotFinite);
    }
    Ok(time)
}
