//! The drive's object dictionary and its CoE SDO server (expedited upload and download, as
//! a MainDevice uses them for these objects; anything else is aborted with its code).

/// One entry of a PDO mapping.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PdoEntry {
    /// Object index.
    pub index: u16,
    /// Sub-index.
    pub sub: u8,
    /// Length, bits.
    pub bits: u8,
}

const fn entry(index: u16, bits: u8) -> PdoEntry {
    PdoEntry {
        index,
        sub: 0,
        bits,
    }
}

/// The drive's default RxPDO 0x1600 (as its EEPROM lists it): controlword, target torque.
pub const DEFAULT_RXPDO: &[PdoEntry] = &[entry(0x6040, 16), entry(0x6071, 16)];
/// The default TxPDO 0x1A00: statusword, position actual.
pub const DEFAULT_TXPDO: &[PdoEntry] = &[entry(0x6041, 16), entry(0x6064, 32)];

/// Abort codes (ETG1000.6 table 41).
pub mod abort {
    /// Object does not exist.
    pub const NO_OBJECT: u32 = 0x0602_0000;
    /// Sub-index does not exist.
    pub const NO_SUBINDEX: u32 = 0x0609_0011;
    /// Attempt to write a read-only object.
    pub const READ_ONLY: u32 = 0x0601_0002;
    /// Object cannot be mapped to the PDO.
    pub const NOT_MAPPABLE: u32 = 0x0604_0041;
    /// Data cannot be transferred in the present device state.
    pub const WRONG_STATE: u32 = 0x0800_0022;
    /// Command specifier not valid or unknown.
    pub const BAD_COMMAND: u32 = 0x0504_0001;
}

/// A scalar object: index, size, value, whether the MainDevice may write and map it.
#[derive(Debug, Clone, Copy)]
struct Scalar {
    index: u16,
    bits: u8,
    value: u32,
    writable: bool,
    mappable: bool,
}

const fn scalar(index: u16, bits: u8, value: u32, writable: bool, mappable: bool) -> Scalar {
    Scalar {
        index,
        bits,
        value,
        writable,
        mappable,
    }
}

/// Rated torque 0x6076, mN·m: target torque 0x6071 is in per mille of it.
pub const RATED_TORQUE_MNM: u32 = 2000;

/// The dictionary: the CiA 402 objects of a CST drive and the PDO assignment.
#[derive(Debug, Clone)]
pub struct Dictionary {
    scalars: [Scalar; 12],
    /// 0x1C12 (outputs) and 0x1C13 (inputs): the assigned PDOs.
    pub assign: [Vec<u16>; 2],
    /// 0x1600 and 0x1A00: their entries.
    pub mapping: [Vec<PdoEntry>; 2],
}

impl Default for Dictionary {
    fn default() -> Self {
        Self {
            scalars: [
                // Device type: CiA 402 servo drive.
                scalar(0x1000, 32, 0x0002_0192, false, false),
                scalar(0x603f, 16, 0, false, true),
                scalar(0x6040, 16, 0, true, true),
                scalar(0x6041, 16, 0, false, true),
                scalar(0x6060, 8, 0, true, true),
                scalar(0x6061, 8, 0, false, true),
                scalar(0x6064, 32, 0, false, true),
                scalar(0x606c, 32, 0, false, true),
                scalar(0x6071, 16, 0, true, true),
                scalar(0x6076, 32, RATED_TORQUE_MNM, false, false),
                scalar(0x6077, 16, 0, false, true),
                // Supported modes: CSP (bit 7) and CST (bit 9).
                scalar(0x6502, 32, (1 << 7) | (1 << 9), false, false),
            ],
            assign: [vec![0x1600], vec![0x1a00]],
            mapping: [DEFAULT_RXPDO.to_vec(), DEFAULT_TXPDO.to_vec()],
        }
    }
}

/// Which PDO set an object belongs to: 0 outputs (RxPDO), 1 inputs (TxPDO).
fn pdo_set(index: u16) -> Option<(usize, bool)> {
    match index {
        0x1c12 => Some((0, true)),
        0x1c13 => Some((1, true)),
        0x1600 => Some((0, false)),
        0x1a00 => Some((1, false)),
        _ => None,
    }
}

impl Dictionary {
    fn scalar(&self, index: u16) -> Option<&Scalar> {
        self.scalars.iter().find(|s| s.index == index)
    }

    /// The value of a scalar object (0 if there is none).
    pub fn get(&self, index: u16) -> u32 {
        self.scalar(index).map_or(0, |s| s.value)
    }

    /// Sets a scalar object (the drive's own side: read-only ones too).
    pub fn set(&mut self, index: u16, value: u32) {
        if let Some(s) = self.scalars.iter_mut().find(|s| s.index == index) {
            s.value = value & mask(s.bits);
        }
    }

    /// SDO upload: (value, bytes) or an abort code.
    pub fn read(&self, index: u16, sub: u8) -> Result<(u32, u8), u32> {
        if let Some((set, is_assign)) = pdo_set(index) {
            let n = if is_assign {
                self.assign[set].len()
            } else {
                self.mapping[set].len()
            };
            return match sub {
                0 => Ok((n as u32, 1)),
                s if usize::from(s) <= n => {
                    let i = usize::from(s) - 1;
                    Ok(if is_assign {
                        (u32::from(self.assign[set][i]), 2)
                    } else {
                        let e = self.mapping[set][i];
                        (
                            (u32::from(e.index) << 16)
                                | (u32::from(e.sub) << 8)
                                | u32::from(e.bits),
                            4,
                        )
                    })
                }
                _ => Err(abort::NO_SUBINDEX),
            };
        }
        let s = self.scalar(index).ok_or(abort::NO_OBJECT)?;
        if sub != 0 {
            return Err(abort::NO_SUBINDEX);
        }
        Ok((s.value, s.bits / 8))
    }

    /// SDO download; `pre_op` is whether the PDO configuration may change now.
    pub fn write(&mut self, index: u16, sub: u8, value: u32, pre_op: bool) -> Result<(), u32> {
        if let Some((set, is_assign)) = pdo_set(index) {
            if !pre_op {
                return Err(abort::WRONG_STATE);
            }
            return self.write_pdo(set, is_assign, sub, value);
        }
        let writable = self.scalar(index).ok_or(abort::NO_OBJECT)?.writable;
        if sub != 0 {
            return Err(abort::NO_SUBINDEX);
        }
        if !writable {
            return Err(abort::READ_ONLY);
        }
        self.set(index, value);
        Ok(())
    }

    fn write_pdo(&mut self, set: usize, is_assign: bool, sub: u8, value: u32) -> Result<(), u32> {
        let s = usize::from(sub);
        if is_assign {
            let list = &mut self.assign[set];
            match sub {
                // Sub 0 truncates (0 clears, then the entries are written, then the count).
                0 if value <= 1 => list.resize(usize::from(value as u8), [0x1600, 0x1a00][set]),
                1 if value as u16 == [0x1600, 0x1a00][set] => {
                    list.resize(list.len().max(1), 0);
                    list[0] = value as u16;
                }
                1 => return Err(abort::NOT_MAPPABLE),
                _ => return Err(abort::NO_SUBINDEX),
            }
            return Ok(());
        }
        let list = &mut self.mapping[set];
        match sub {
            0 if value <= 8 => {
                list.resize(value as usize, entry(0, 0));
                Ok(())
            }
            0 => Err(abort::NO_SUBINDEX),
            1..=8 => {
                let e = PdoEntry {
                    index: (value >> 16) as u16,
                    sub: (value >> 8) as u8,
                    bits: value as u8,
                };
                let ok = self
                    .scalars
                    .iter()
                    .any(|o| o.index == e.index && o.mappable && o.bits == e.bits && e.sub == 0);
                if !ok {
                    return Err(abort::NOT_MAPPABLE);
                }
                if list.len() < s {
                    list.resize(s, entry(0, 0));
                }
                list[s - 1] = e;
                Ok(())
            }
            _ => Err(abort::NO_SUBINDEX),
        }
    }

    /// The entries of the PDOs assigned to a set, in order.
    pub fn layout(&self, set: usize) -> impl Iterator<Item = PdoEntry> + '_ {
        self.assign[set]
            .iter()
            .flat_map(move |_| self.mapping[set].iter().copied())
    }

    /// Length of a set's process data, bytes.
    pub fn len(&self, set: usize) -> usize {
        self.layout(set).map(|e| usize::from(e.bits)).sum::<usize>() / 8
    }

    /// Copies the inputs (TxPDO) into `buf`.
    pub fn pack_inputs(&self, buf: &mut [u8]) {
        let mut at = 0;
        for e in self.layout(1) {
            let n = usize::from(e.bits / 8);
            let v = self.get(e.index).to_le_bytes();
            if let Some(dst) = buf.get_mut(at..at + n) {
                dst.copy_from_slice(&v[..n]);
            }
            at += n;
        }
    }

    /// Takes the outputs (RxPDO) from `buf`.
    pub fn unpack_outputs(&mut self, buf: &[u8]) {
        let mut at = 0;
        let n = if self.assign[0].is_empty() {
            0
        } else {
            self.mapping[0].len()
        };
        for i in 0..n {
            let e = self.mapping[0][i];
            let n = usize::from(e.bits / 8);
            if let Some(src) = buf.get(at..at + n) {
                let mut v = [0u8; 4];
                v[..n].copy_from_slice(src);
                self.set(e.index, u32::from_le_bytes(v));
            }
            at += n;
        }
    }
}

fn mask(bits: u8) -> u32 {
    if bits >= 32 {
        u32::MAX
    } else {
        (1 << bits) - 1
    }
}

/// Answers one CoE mailbox request (`req`: the mailbox header and the CoE frame); returns
/// the response to put in the drive's mailbox.
pub fn serve(od: &mut Dictionary, req: &[u8], pre_op: bool) -> Option<Vec<u8>> {
    // Mailbox header (6) + CoE header (2) + SDO command, index, sub-index (4) + data (4).
    if req.len() < 16 || req[5] & 0x0f != 0x03 || (u16::from_le_bytes([req[6], req[7]]) >> 12) != 2
    {
        return None;
    }
    let (cmd, index, sub) = (req[8], u16::from_le_bytes([req[9], req[10]]), req[11]);
    let data = u32::from_le_bytes([req[12], req[13], req[14], req[15]]);
    let result = match cmd >> 5 {
        // Upload (read).
        2 => od.read(index, sub).map(|(v, n)| (0x43 | ((4 - n) << 2), v)),
        // Download (write), expedited.
        1 if cmd & 0x02 != 0 => {
            let n = if cmd & 0x01 != 0 {
                4 - ((cmd >> 2) & 3)
            } else {
                4
            };
            let v = data & mask(n * 8);
            od.write(index, sub, v, pre_op).map(|()| (0x60, 0))
        }
        _ => Err(abort::BAD_COMMAND),
    };
    let (cmd, value) = match result {
        Ok(r) => r,
        Err(code) => (0x80, code),
    };
    let mut resp = vec![0u8; 16];
    resp[0..2].copy_from_slice(&10u16.to_le_bytes());
    resp[5] = 0x03 | (req[5] & 0x70);
    // CoE header: SDO response (3).
    resp[6..8].copy_from_slice(&(3u16 << 12).to_le_bytes());
    resp[8] = cmd;
    resp[9..11].copy_from_slice(&index.to_le_bytes());
    resp[11] = sub;
    resp[12..16].copy_from_slice(&value.to_le_bytes());
    Some(resp)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ethercat_pdo_assignment_is_written_as_a_maindevice_does_and_read_back() {
        let mut od = Dictionary::default();
        od.write(0x1c12, 0, 0, true).unwrap();
        od.write(0x1600, 0, 0, true).unwrap();
        for (i, v) in [0x6040_0010u32, 0x6071_0010, 0x6060_0008]
            .iter()
            .enumerate()
        {
            od.write(0x1600, i as u8 + 1, *v, true).unwrap();
        }
        od.write(0x1600, 0, 3, true).unwrap();
        od.write(0x1c12, 1, 0x1600, true).unwrap();
        od.write(0x1c12, 0, 1, true).unwrap();
        assert_eq!(od.read(0x1600, 3), Ok((0x6060_0008, 4)));
        assert_eq!(od.len(0), 5);
        assert_eq!(
            od.write(0x1600, 1, 0x6076_0020, true),
            Err(abort::NOT_MAPPABLE)
        );
        assert_eq!(od.write(0x1600, 0, 0, false), Err(abort::WRONG_STATE));
    }
}
