//! The UDP pose stream's datagram format.

use swarm_hardware::pose::*;

#[test]
fn a_pose_datagram_round_trips_with_the_documented_layout() {
    let recs = [
        PoseRecord {
            id: 3307,
            x: -1.0,
            y: 0.25,
            theta: 1.5,
        },
        PoseRecord {
            id: 7,
            x: 0.5,
            y: -0.125,
            theta: -3.0,
        },
    ];
    let b = encode(12.5, &recs);
    assert_eq!(b.len(), 16 + 2 * 28);
    assert_eq!(&b[0..4], b"E3PS");
    assert_eq!(&b[4..6], &[1, 0]);
    assert_eq!(&b[6..8], &[2, 0]);
    assert_eq!(&b[8..16], &12.5f64.to_le_bytes());
    assert_eq!(&b[16..20], &3307u32.to_le_bytes());
    assert_eq!(&b[20..28], &(-1.0f64).to_le_bytes());
    assert_eq!(&b[36..44], &1.5f64.to_le_bytes());
    let mut out = Vec::new();
    assert_eq!(decode(&b, &mut out), Ok(12.5));
    assert_eq!(out, recs);
}

#[test]
fn malformed_pose_datagrams_are_rejected_whole() {
    let rec = PoseRecord {
        id: 1,
        x: 0.0,
        y: 0.0,
        theta: 0.0,
    };
    let good = encode(1.0, &[rec]);
    let mut out = Vec::new();
    assert_eq!(decode(&good[..20], &mut out), Err(PoseError::Length(20)));
    let mut bad = good.clone();
    bad[0] = b'X';
    assert_eq!(decode(&bad, &mut out), Err(PoseError::Magic));
    let mut bad = good.clone();
    bad[4] = 2;
    assert_eq!(decode(&bad, &mut out), Err(PoseError::Version(2)));
    let nan = encode(1.0, &[PoseRecord { x: f64::NAN, ..rec }]);
    assert_eq!(decode(&nan, &mut out), Err(PoseError::NotFinite));
    assert!(out.is_empty());
}
