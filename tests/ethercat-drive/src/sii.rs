//! The drive's SII EEPROM image: identity, the standard mailbox, and the categories a
//! MainDevice reads at bring-up (strings, general, FMMU, sync managers, TxPDO and RxPDO).

use crate::coe::{DEFAULT_RXPDO, DEFAULT_TXPDO, PdoEntry};

/// Vendor id of the emulated drive (not a registered one: it stands in for hardware).
pub const VENDOR_ID: u32 = 0x0000_0e5d;
/// Product code.
pub const PRODUCT_ID: u32 = 0x0000_0402;
/// Revision.
pub const REVISION: u32 = 0x0001_0000;
/// Serial number.
pub const SERIAL: u32 = 0x0000_0013;
/// The device name in the strings category.
pub const NAME: &str = "EmuDrive CST";

/// Mailbox and process-data buffers in ESC memory (SM0..SM3).
pub const MBOX_OUT: u16 = 0x1000;
/// Mailbox from the drive (SM1).
pub const MBOX_IN: u16 = 0x1080;
/// Size of each mailbox, bytes.
pub const MBOX_LEN: u16 = 128;
/// Outputs (RxPDO, SM2).
pub const PD_OUT: u16 = 0x1100;
/// Inputs (TxPDO, SM3).
pub const PD_IN: u16 = 0x1180;

fn category(out: &mut Vec<u8>, kind: u16, mut data: Vec<u8>) {
    if data.len() % 2 == 1 {
        data.push(0);
    }
    out.extend_from_slice(&kind.to_le_bytes());
    out.extend_from_slice(&((data.len() / 2) as u16).to_le_bytes());
    out.extend_from_slice(&data);
}

fn pdo(index: u16, sm: u8, entries: &[PdoEntry]) -> Vec<u8> {
    let mut d = vec![];
    d.extend_from_slice(&index.to_le_bytes());
    d.extend_from_slice(&[entries.len() as u8, sm, 0, 0, 0, 0]);
    for e in entries {
        d.extend_from_slice(&e.index.to_le_bytes());
        // sub index, name, data type (0: unspecified), bit length, flags
        d.extend_from_slice(&[e.sub, 0, 0, e.bits, 0, 0]);
    }
    d
}

fn sm(start: u16, len: u16, control: u8, kind: u8) -> [u8; 8] {
    let [a, b] = start.to_le_bytes();
    let [c, d] = len.to_le_bytes();
    [a, b, c, d, control, 0, 1, kind]
}

/// The EEPROM contents, bytes.
pub fn image() -> Vec<u8> {
    let mut e = vec![0u8; 0x80];
    for (i, v) in [VENDOR_ID, PRODUCT_ID, REVISION, SERIAL].iter().enumerate() {
        e[0x10 + 4 * i..0x14 + 4 * i].copy_from_slice(&v.to_le_bytes());
    }
    // Standard mailbox: receive offset/size, send offset/size, protocols (CoE).
    for (i, v) in [MBOX_OUT, MBOX_LEN, MBOX_IN, MBOX_LEN, 0x0004]
        .iter()
        .enumerate()
    {
        e[0x30 + 2 * i..0x32 + 2 * i].copy_from_slice(&v.to_le_bytes());
    }
    // EEPROM size: 2 kbit - 1.
    e[0x7c..0x7e].copy_from_slice(&1u16.to_le_bytes());
    let mut strings = vec![1, NAME.len() as u8];
    strings.extend_from_slice(NAME.as_bytes());
    category(&mut e, 10, strings);
    let mut general = vec![0u8; 32];
    // Order number and name: string 1 (a MainDevice shows the order number as the name).
    general[2] = 1;
    general[3] = 1;
    general[5] = 0x01; // CoE: SDO, no complete access
    category(&mut e, 30, general);
    category(&mut e, 40, vec![1, 2, 3, 0xff]);
    let mut sms = vec![];
    sms.extend_from_slice(&sm(MBOX_OUT, MBOX_LEN, 0x26, 1));
    sms.extend_from_slice(&sm(MBOX_IN, MBOX_LEN, 0x22, 2));
    sms.extend_from_slice(&sm(PD_OUT, 0, 0x64, 3));
    sms.extend_from_slice(&sm(PD_IN, 0, 0x20, 4));
    category(&mut e, 41, sms);
    category(&mut e, 50, pdo(0x1a00, 3, DEFAULT_TXPDO));
    category(&mut e, 51, pdo(0x1600, 2, DEFAULT_RXPDO));
    e.extend_from_slice(&[0xff, 0xff]);
    e
}
