//! The Elisa-3 base-station packets, byte for byte as GCtronic's `elisa3_remote_library`
//! (github.com/gctronic/elisa3_remote_library, commit 25d4a10, files `elisa3-lib.c` and
//! `usb-comm.c`) exchanges them with the radio dongle. Layouts are derived from that code
//! (cited per item), not copied from it.
//!
//! **OUT** (host → base station, bulk endpoint 0x01, 64 bytes): byte 0 is the command
//! (0x27 "change robot state"); then four 15-byte robot slots at offset `1 + 15·s`:
//!
//! | slot byte | content |
//! |---|---|
//! | 0 | red LED (0–100) |
//! | 1 | blue LED |
//! | 2 | green LED |
//! | 3 | flags (bits 0–1 IRs, 2 TV remote, 3 sleep, 4 calibrate, 6 obstacle avoidance, 7 cliff avoidance) |
//! | 4 | right speed, sign-magnitude: bit 7 = forward, bits 0–6 magnitude |
//! | 5 | left speed, same encoding |
//! | 6 | small green LEDs, one bit each |
//! | 7 | flags1 (bit 0 = calibrate odometry) |
//! | 8 | payload id (incremented every packet; the firmware drops a payload equal to the last) |
//! | 9–12 | unused (0) |
//! | 13, 14 | robot address, high byte then low byte |
//!
//! Bytes 61–63 are unused (the library sends `PACKETS_SIZE - UNUSED_BYTES` = 61 meaningful
//! bytes in a 64-byte transfer). A slot with address 0 is empty (the library leaves
//! unassigned addresses at 0).
//!
//! **IN** (base station → host, bulk endpoint 0x81, 64 bytes): four 16-byte ack payloads, one
//! per slot of the OUT packet it answers. Byte 0 of each: 0 = sent (no ack), 1 = ack,
//! 2 = transfer failed, 3–7 = which sensor block bytes 1–15 carry ([`Ack`]). Multi-byte
//! values are little-endian.

/// USB vendor id of the base station (`usb-comm.c:27`).
pub const USB_VID: u16 = 0x1915;
/// USB product id of the base station (`usb-comm.c:27`).
pub const USB_PID: u16 = 0x0101;
/// Bulk OUT endpoint (`usb-comm.c:36`).
pub const EP_OUT: u8 = 0x01;
/// Bulk IN endpoint (`usb-comm.c:55`).
pub const EP_IN: u8 = 0x81;
/// Every transfer is 64 bytes (`elisa3-lib.c:37`, `usb-comm.c:36`).
pub const PACKET_SIZE: usize = 64;
/// Robots per packet (`elisa3-lib.c:33`).
pub const ROBOTS_PER_PACKET: usize = 4;
/// A robot slot of an OUT packet: 13 payload + 2 address bytes (`elisa3-lib.c:34-36`).
pub const SLOT_SIZE: usize = 15;
/// An ack payload of an IN packet (`elisa3-lib.c:1637`: "16 bytes for each one").
pub const ACK_SIZE: usize = 16;
/// The "change robot state" command (`elisa3-lib.c:44,172`).
pub const CMD_STATE: u8 = 0x27;
/// The library sends one packet every 4 ms (`elisa3-lib.c:2052`): 250 packets per second.
pub const PACKET_PERIOD_S: f64 = 0.004;
/// The largest speed magnitude of the sign-magnitude byte.
pub const SPEED_MAX: u8 = 127;

/// Why a packet could not be decoded.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum PacketError {
    /// The first byte is not [`CMD_STATE`] (the byte found).
    #[error("an OUT packet starts with command 0x{0:02x}, expected 0x27")]
    BadCommand(u8),
}

/// Encode a signed speed as the sign-magnitude byte of `elisa3-lib.c:135-141` (`speed()`):
/// forward (≥ 0) sets bit 7; the magnitude is clamped to 0–127.
pub fn speed_byte(v: i16) -> u8 {
    let m = v.unsigned_abs().min(SPEED_MAX as u16) as u8;
    if v >= 0 {
        m | 0x80
    } else {
        m & 0x7F
    }
}

/// Decode a sign-magnitude speed byte (the firmware's reading of `speed_byte`).
pub fn speed_from_byte(b: u8) -> i16 {
    let m = (b & 0x7F) as i16;
    if b & 0x80 != 0 {
        m
    } else {
        -m
    }
}

/// What one robot is told (a slot's payload, `elisa3-lib.c:1476-1486`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RobotCommand {
    /// Red LED (0–100).
    pub red: u8,
    /// Blue LED (0–100).
    pub blue: u8,
    /// Green LED (0–100).
    pub green: u8,
    /// Flags (bits 0–1 IRs, 2 TV remote, 3 sleep, 4 calibrate, 6 obstacle, 7 cliff avoidance).
    pub flags: u8,
    /// Right wheel, −127..=127 (positive forward).
    pub right: i16,
    /// Left wheel, −127..=127.
    pub left: i16,
    /// Small green LEDs, one bit each.
    pub small_leds: u8,
    /// flags1 (bit 0: calibrate odometry).
    pub flags1: u8,
}

impl RobotCommand {
    /// Wheels stopped, LEDs off, no flags.
    pub const STOP: RobotCommand = RobotCommand {
        red: 0,
        blue: 0,
        green: 0,
        flags: 0,
        right: 0,
        left: 0,
        small_leds: 0,
        flags1: 0,
    };

    /// Whether both wheels are stopped.
    pub fn is_stopped(&self) -> bool {
        self.left == 0 && self.right == 0
    }
}

/// One slot of an OUT packet: a robot address and its command.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Slot {
    /// The robot's address (0: an empty slot).
    pub address: u16,
    /// What the robot is told.
    pub command: RobotCommand,
}

/// A decoded OUT packet.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct OutPacket {
    /// `None` where the address is 0 (empty slot).
    pub slots: [Option<Slot>; ROBOTS_PER_PACKET],
    /// The payload id (the firmware drops a payload equal to the last).
    pub payload_id: u8,
}

/// Encode an OUT packet: command 0x27, four slots (empty ones all zero but for the payload
/// id), every slot carrying `payload_id` (`elisa3-lib.c:1472-1486`).
pub fn encode_out(slots: &[Option<Slot>; ROBOTS_PER_PACKET], payload_id: u8) -> [u8; PACKET_SIZE] {
    let mut b = [0u8; PACKET_SIZE];
    b[0] = CMD_STATE;
    for (s, slot) in slots.iter().enumerate() {
        let o = 1 + s * SLOT_SIZE;
        b[o + 8] = payload_id;
        let Some(slot) = slot else { continue };
        let c = &slot.command;
        b[o] = c.red;
        b[o + 1] = c.blue;
        b[o + 2] = c.green;
        b[o + 3] = c.flags;
        b[o + 4] = speed_byte(c.right);
        b[o + 5] = speed_byte(c.left);
        b[o + 6] = c.small_leds;
        b[o + 7] = c.flags1;
        b[o + 13] = (slot.address >> 8) as u8;
        b[o + 14] = (slot.address & 0xFF) as u8;
    }
    b
}

/// Decode an OUT packet (what the base station — or the emulator — reads).
pub fn decode_out(b: &[u8; PACKET_SIZE]) -> Result<OutPacket, PacketError> {
    if b[0] != CMD_STATE {
        return Err(PacketError::BadCommand(b[0]));
    }
    let mut p = OutPacket {
        payload_id: b[1 + 8],
        ..OutPacket::default()
    };
    for s in 0..ROBOTS_PER_PACKET {
        let o = 1 + s * SLOT_SIZE;
        let address = ((b[o + 13] as u16) << 8) | b[o + 14] as u16;
        if address == 0 {
            continue;
        }
        p.slots[s] = Some(Slot {
            address,
            command: RobotCommand {
                red: b[o],
                blue: b[o + 1],
                green: b[o + 2],
                flags: b[o + 3],
                right: speed_from_byte(b[o + 4]),
                left: speed_from_byte(b[o + 5]),
                small_leds: b[o + 6],
                flags1: b[o + 7],
            },
        });
    }
    Ok(p)
}

/// One ack payload (`elisa3-lib.c:1670-1742`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Ack {
    /// 0: sent, no ack received.
    Sent,
    /// 1: ack received (without data).
    Acked,
    /// 2: transfer failed.
    Failed,
    /// 3: proximity 0, 1, 2, 3, 5, 6, 7 and the robot's flags (`elisa3-lib.c:1689-1699`).
    Proximity {
        /// Proximity of sensors 0, 1, 2, 3, 5, 6, 7 ([`BLOCK_SENSORS`]).
        prox: [u16; 7],
        /// The robot's flags byte.
        flags: u8,
    },
    /// 4: proximity 4, ground 0–3, accelerometer x, y, TV remote (`elisa3-lib.c:1701-1710`).
    Ground {
        /// Proximity of sensor 4.
        prox4: u16,
        /// Ground sensors 0–3.
        ground: [u16; 4],
        /// Accelerometer x.
        acc_x: i16,
        /// Accelerometer y.
        acc_y: i16,
        /// The TV remote's last code.
        tv_remote: u8,
    },
    /// 5: ambient proximity 0, 1, 2, 3, 5, 6, 7 and the selector (`elisa3-lib.c:1712-1721`).
    Ambient {
        /// Ambient proximity of sensors 0, 1, 2, 3, 5, 6, 7 ([`BLOCK_SENSORS`]).
        ambient: [u16; 7],
        /// The selector's position.
        selector: u8,
    },
    /// 6: ambient proximity 4, ambient ground 0–3, accelerometer z, battery ADC, heading/2
    /// (`elisa3-lib.c:1723-1732`).
    AmbientGround {
        /// Ambient proximity of sensor 4.
        ambient4: u16,
        /// Ambient ground sensors 0–3.
        ground_ambient: [u16; 4],
        /// Accelerometer z.
        acc_z: i16,
        /// Battery ADC reading.
        battery: u16,
        /// Heading / 2.
        heading_half: u8,
    },
    /// 7: odometry: motor steps, θ in 0.1°, x, y (mm), gyro z/64 (`elisa3-lib.c:1734-1741`).
    Odometry {
        /// Left motor steps.
        left_steps: i32,
        /// Right motor steps.
        right_steps: i32,
        /// Odometry heading θ (0.1°).
        theta_decideg: i16,
        /// Odometry x (mm).
        x: i16,
        /// Odometry y (mm).
        y: i16,
        /// Gyro z / 64.
        gyro_z: i8,
    },
    /// Any other first byte.
    Unknown(u8),
}

fn u16_at(b: &[u8], o: usize) -> u16 {
    u16::from_le_bytes([b[o], b[o + 1]])
}

fn i16_at(b: &[u8], o: usize) -> i16 {
    i16::from_le_bytes([b[o], b[o + 1]])
}

fn put16(b: &mut [u8], o: usize, v: [u8; 2]) {
    b[o] = v[0];
    b[o + 1] = v[1];
}

/// Where the seven values of a type-3 / type-5 block go among the eight sensors.
pub const BLOCK_SENSORS: [usize; 7] = [0, 1, 2, 3, 5, 6, 7];

impl Ack {
    /// Did the robot answer (status ≥ 3: a sensor block)? `elisa3-lib.c:1676` counts
    /// statuses ≤ 2 as errors.
    pub fn has_data(&self) -> bool {
        !matches!(self, Ack::Sent | Ack::Acked | Ack::Failed)
    }

    /// Decode a 16-byte ack payload.
    pub fn decode(b: &[u8; ACK_SIZE]) -> Ack {
        let seven = |o: usize| -> [u16; 7] { std::array::from_fn(|k| u16_at(b, o + 2 * k)) };
        let four = |o: usize| -> [u16; 4] { std::array::from_fn(|k| u16_at(b, o + 2 * k)) };
        match b[0] {
            0 => Ack::Sent,
            1 => Ack::Acked,
            2 => Ack::Failed,
            3 => Ack::Proximity {
                prox: seven(1),
                flags: b[15],
            },
            4 => Ack::Ground {
                prox4: u16_at(b, 1),
                ground: four(3),
                acc_x: i16_at(b, 11),
                acc_y: i16_at(b, 13),
                tv_remote: b[15],
            },
            5 => Ack::Ambient {
                ambient: seven(1),
                selector: b[15],
            },
            6 => Ack::AmbientGround {
                ambient4: u16_at(b, 1),
                ground_ambient: four(3),
                acc_z: i16_at(b, 11),
                battery: u16_at(b, 13),
                heading_half: b[15],
            },
            7 => Ack::Odometry {
                left_steps: i32::from_le_bytes([b[1], b[2], b[3], b[4]]),
                right_steps: i32::from_le_bytes([b[5], b[6], b[7], b[8]]),
                theta_decideg: i16_at(b, 9),
                x: i16_at(b, 11),
                y: i16_at(b, 13),
                gyro_z: b[15] as i8,
            },
            t => Ack::Unknown(t),
        }
    }

    /// Encode as a 16-byte ack payload (the inverse of [`Ack::decode`]).
    pub fn encode(&self) -> [u8; ACK_SIZE] {
        let mut b = [0u8; ACK_SIZE];
        match *self {
            Ack::Sent => b[0] = 0,
            Ack::Acked => b[0] = 1,
            Ack::Failed => b[0] = 2,
            Ack::Proximity { prox, flags } => {
                b[0] = 3;
                for (k, v) in prox.iter().enumerate() {
                    put16(&mut b, 1 + 2 * k, v.to_le_bytes());
                }
                b[15] = flags;
            }
            Ack::Ground {
                prox4,
                ground,
                acc_x,
                acc_y,
                tv_remote,
            } => {
                b[0] = 4;
                put16(&mut b, 1, prox4.to_le_bytes());
                for (k, v) in ground.iter().enumerate() {
                    put16(&mut b, 3 + 2 * k, v.to_le_bytes());
                }
                put16(&mut b, 11, acc_x.to_le_bytes());
                put16(&mut b, 13, acc_y.to_le_bytes());
                b[15] = tv_remote;
            }
            Ack::Ambient { ambient, selector } => {
                b[0] = 5;
                for (k, v) in ambient.iter().enumerate() {
                    put16(&mut b, 1 + 2 * k, v.to_le_bytes());
                }
                b[15] = selector;
            }
            Ack::AmbientGround {
                ambient4,
                ground_ambient,
                acc_z,
                battery,
                heading_half,
            } => {
                b[0] = 6;
                put16(&mut b, 1, ambient4.to_le_bytes());
                for (k, v) in ground_ambient.iter().enumerate() {
                    put16(&mut b, 3 + 2 * k, v.to_le_bytes());
                }
                put16(&mut b, 11, acc_z.to_le_bytes());
                put16(&mut b, 13, battery.to_le_bytes());
                b[15] = heading_half;
            }
            Ack::Odometry {
                left_steps,
                right_steps,
                theta_decideg,
                x,
                y,
                gyro_z,
            } => {
                b[0] = 7;
                b[1..5].copy_from_slice(&left_steps.to_le_bytes());
                b[5..9].copy_from_slice(&right_steps.to_le_bytes());
                put16(&mut b, 9, theta_decideg.to_le_bytes());
                put16(&mut b, 11, x.to_le_bytes());
                put16(&mut b, 13, y.to_le_bytes());
                b[15] = gyro_z as u8;
            }
            Ack::Unknown(t) => b[0] = t,
        }
        b
    }
}

/// Split an IN packet into its four acks (`elisa3-lib.c:1633-1637`: slot `s` at `16·s`).
pub fn decode_in(b: &[u8; PACKET_SIZE]) -> [Ack; ROBOTS_PER_PACKET] {
    std::array::from_fn(|s| {
        let mut a = [0u8; ACK_SIZE];
        a.copy_from_slice(&b[s * ACK_SIZE..(s + 1) * ACK_SIZE]);
        Ack::decode(&a)
    })
}

/// Assemble an IN packet from four acks.
pub fn encode_in(acks: &[Ack; ROBOTS_PER_PACKET]) -> [u8; PACKET_SIZE] {
    let mut b = [0u8; PACKET_SIZE];
    for (s, a) in acks.iter().enumerate() {
        b[s * ACK_SIZE..(s + 1) * ACK_SIZE].copy_from_slice(&a.encode());
    }
    b
}

/// Per-robot refresh rate of a roster of `n` robots: four per 4 ms packet, cycling, so
/// 250 / ⌈n/4⌉ Hz.
pub fn refresh_hz(n: usize) -> f64 {
    let packets = n.div_ceil(ROBOTS_PER_PACKET).max(1);
    1.0 / (PACKET_PERIOD_S * packets as f64)
}
