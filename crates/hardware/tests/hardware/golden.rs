//! Golden bytes of the base-station packets, against the layouts of GCtronic's
//! `elisa3_remote_library` (commit 25d4a10): `elisa3-lib.c` and `usb-comm.c`, lines cited.

use swarm_hardware::packet::*;

/// `elisa3-lib.c:135-141` (`speed()`): forward sets bit 7, backward is the bare magnitude.
#[test]
fn speeds_are_sign_magnitude_with_bit7_forward() {
    assert_eq!(speed_byte(0), 0x80);
    assert_eq!(speed_byte(1), 0x81);
    assert_eq!(speed_byte(50), 0xB2);
    assert_eq!(speed_byte(127), 0xFF);
    assert_eq!(speed_byte(-1), 0x01);
    assert_eq!(speed_byte(-30), 0x1E);
    assert_eq!(speed_byte(-127), 0x7F);
    // out of range saturates at the 7-bit magnitude
    assert_eq!(speed_byte(300), 0xFF);
    assert_eq!(speed_byte(-300), 0x7F);
    for v in -127..=127 {
        assert_eq!(speed_from_byte(speed_byte(v)), v);
    }
}

/// `elisa3-lib.c:172` (command 0x27), `:1476-1486` (slot 0 bytes +1..+9, address at +14,
/// +15), `:34-36` (15-byte slots), `:1578` (61 meaningful bytes of the 64 sent).
#[test]
fn an_out_packet_for_one_robot_matches_the_library_layout() {
    let slot = Slot {
        address: 3307, // 0x0CEB
        command: RobotCommand {
            red: 10,
            blue: 20,
            green: 30,
            flags: 0x03,
            right: 50,
            left: -30,
            small_leds: 0x55,
            flags1: 0x01,
        },
    };
    let b = encode_out(&[Some(slot), None, None, None], 7);
    let mut want = [0u8; 64];
    want[0] = 0x27;
    want[1..16].copy_from_slice(&[
        10, 20, 30, 0x03, 0xB2, 0x1E, 0x55, 0x01, 7, 0, 0, 0, 0, 0x0C, 0xEB,
    ]);
    // the library writes the payload id into every slot (`:1499, :1526, :1553`)
    want[16 + 8] = 7;
    want[31 + 8] = 7;
    want[46 + 8] = 7;
    assert_eq!(b, want);
    let p = decode_out(&b).unwrap();
    assert_eq!(p.payload_id, 7);
    assert_eq!(p.slots, [Some(slot), None, None, None]);
}

/// Four robots per packet, slot `s` at `1 + 15·s` (`elisa3-lib.c:1476-1567`).
#[test]
fn four_robots_fill_the_four_slots_in_order() {
    let slots: [Option<Slot>; 4] = std::array::from_fn(|s| {
        Some(Slot {
            address: 0x0100 * (s as u16 + 1) + s as u16,
            command: RobotCommand {
                right: 10 * s as i16,
                left: -(10 * s as i16) - 1,
                ..RobotCommand::STOP
            },
        })
    });
    let b = encode_out(&slots, 255);
    for s in 0..4 {
        let o = 1 + 15 * s;
        assert_eq!(b[o + 4], 0x80 | (10 * s as u8), "right speed of slot {s}");
        assert_eq!(b[o + 5], 10 * s as u8 + 1, "left speed of slot {s}");
        assert_eq!(b[o + 8], 255, "payload id of slot {s}");
        assert_eq!(b[o + 13], s as u8 + 1, "address high of slot {s}");
        assert_eq!(b[o + 14], s as u8, "address low of slot {s}");
    }
    assert_eq!(&b[61..], &[0, 0, 0]);
    assert_eq!(decode_out(&b).unwrap().slots, slots);
}

#[test]
fn an_out_packet_with_another_command_is_rejected() {
    let mut b = encode_out(&[None; 4], 0);
    b[0] = 0x28; // "goto base-station bootloader" (`elisa3-lib.c:44`)
    assert_eq!(decode_out(&b), Err(PacketError::BadCommand(0x28)));
}

/// `elisa3-lib.c:1670-1676`: statuses 0 (sent), 1 (ack), 2 (failed) carry no data.
#[test]
fn status_acks_decode_without_data() {
    let mut b = [0u8; 16];
    assert_eq!(Ack::decode(&b), Ack::Sent);
    b[0] = 1;
    assert_eq!(Ack::decode(&b), Ack::Acked);
    b[0] = 2;
    assert_eq!(Ack::decode(&b), Ack::Failed);
    assert!(!Ack::Failed.has_data());
    b[0] = 9;
    assert_eq!(Ack::decode(&b), Ack::Unknown(9));
}

/// Little-endian 16-bit values at bytes 1..15 of the ack (`elisa3-lib.c:1689-1732`).
fn le_block(kind: u8, vals: [u16; 7], last: u8) -> [u8; 16] {
    let mut b = [0u8; 16];
    b[0] = kind;
    for (k, v) in vals.iter().enumerate() {
        b[1 + 2 * k] = (v & 0xFF) as u8;
        b[2 + 2 * k] = (v >> 8) as u8;
    }
    b[15] = last;
    b
}

/// Type 3, `elisa3-lib.c:1689-1699`: prox 0, 1, 2, 3, 5, 6, 7, then the flags byte.
#[test]
fn a_type3_ack_carries_seven_proximity_values_and_flags() {
    let b = le_block(3, [1, 258, 1023, 4, 5, 600, 7], 0xA5);
    let a = Ack::decode(&b);
    assert_eq!(
        a,
        Ack::Proximity {
            prox: [1, 258, 1023, 4, 5, 600, 7],
            flags: 0xA5
        }
    );
    assert_eq!(a.encode(), b);
    assert_eq!(BLOCK_SENSORS, [0, 1, 2, 3, 5, 6, 7]);
}

/// Type 4, `elisa3-lib.c:1701-1710`: prox 4, ground 0–3, acc x, acc y, TV remote.
#[test]
fn a_type4_ack_carries_prox4_ground_and_acceleration() {
    let b = le_block(4, [300, 10, 20, 30, 40, (-5i16) as u16, 64], 3);
    let a = Ack::decode(&b);
    assert_eq!(
        a,
        Ack::Ground {
            prox4: 300,
            ground: [10, 20, 30, 40],
            acc_x: -5,
            acc_y: 64,
            tv_remote: 3
        }
    );
    assert_eq!(a.encode(), b);
}

/// Type 5, `elisa3-lib.c:1712-1721`: ambient 0, 1, 2, 3, 5, 6, 7, selector.
#[test]
fn a_type5_ack_carries_ambient_light_and_the_selector() {
    let b = le_block(5, [11, 12, 13, 14, 15, 16, 17], 9);
    let a = Ack::decode(&b);
    assert_eq!(
        a,
        Ack::Ambient {
            ambient: [11, 12, 13, 14, 15, 16, 17],
            selector: 9
        }
    );
    assert_eq!(a.encode(), b);
}

/// Type 6, `elisa3-lib.c:1723-1732`: ambient 4, ground ambient 0–3, acc z, battery, heading/2.
#[test]
fn a_type6_ack_carries_ambient_ground_acc_z_and_battery() {
    let b = le_block(6, [21, 22, 23, 24, 25, (-64i16) as u16, 912], 90);
    let a = Ack::decode(&b);
    assert_eq!(
        a,
        Ack::AmbientGround {
            ambient4: 21,
            ground_ambient: [22, 23, 24, 25],
            acc_z: -64,
            battery: 912,
            heading_half: 90
        }
    );
    assert_eq!(a.encode(), b);
}

/// Type 7, `elisa3-lib.c:1734-1741`: left steps (i32), right steps (i32), θ (0.1°), x, y,
/// gyro z.
#[test]
fn a_type7_ack_carries_odometry() {
    let mut b = [0u8; 16];
    b[0] = 7;
    b[1..5].copy_from_slice(&(-100_000i32).to_le_bytes());
    b[5..9].copy_from_slice(&(123_456i32).to_le_bytes());
    b[9..11].copy_from_slice(&(-1800i16).to_le_bytes());
    b[11..13].copy_from_slice(&(250i16).to_le_bytes());
    b[13..15].copy_from_slice(&(-999i16).to_le_bytes());
    b[15] = 0xFE;
    let a = Ack::decode(&b);
    assert_eq!(
        a,
        Ack::Odometry {
            left_steps: -100_000,
            right_steps: 123_456,
            theta_decideg: -1800,
            x: 250,
            y: -999,
            gyro_z: -2
        }
    );
    assert_eq!(a.encode(), b);
}

/// `elisa3-lib.c:1633-1637`: the IN packet is four 16-byte acks, robot `s` at byte `16·s`.
#[test]
fn an_in_packet_is_four_acks_at_16_byte_offsets() {
    let acks = [
        Ack::Failed,
        Ack::Proximity {
            prox: [1, 2, 3, 4, 5, 6, 7],
            flags: 0,
        },
        Ack::Sent,
        Ack::Unknown(200),
    ];
    let b = encode_in(&acks);
    assert_eq!(b[0], 2);
    assert_eq!(b[16], 3);
    assert_eq!(&b[17..19], &[1, 0]);
    assert_eq!(b[32], 0);
    assert_eq!(b[48], 200);
    assert_eq!(decode_in(&b), acks);
}

/// `usb-comm.c:27,36,55`.
#[test]
fn the_usb_identifiers_are_the_base_stations() {
    assert_eq!((USB_VID, USB_PID), (0x1915, 0x0101));
    assert_eq!((EP_OUT, EP_IN), (0x01, 0x81));
    assert_eq!(PACKET_SIZE, 64);
}

/// 250 packets per second (`elisa3-lib.c:2052`), four robots each.
#[test]
fn each_robot_is_refreshed_at_250_over_its_packet_count() {
    assert_eq!(refresh_hz(1), 250.0);
    assert_eq!(refresh_hz(4), 250.0);
    assert_eq!(refresh_hz(5), 125.0);
    assert_eq!(refresh_hz(20), 50.0);
    assert_eq!(refresh_hz(100), 10.0);
}
