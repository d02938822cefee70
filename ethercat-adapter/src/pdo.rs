//! The CiA 402 objects this adapter maps, and the process data they make: which object sits
//! at which byte of the RxPDO and TxPDO, as assigned by SDO in PreOp.
//!
//! Mapped, and why: the controlword 0x6040 and target torque 0x6071 are the command of CST;
//! modes of operation 0x6060 (optional) keeps the drive in CST every cycle. The statusword
//! 0x6041 and position actual 0x6064 are the sample; velocity actual 0x606C and torque actual
//! 0x6077 are diagnostics; error code 0x603F names a drive fault; modes display 0x6061
//! confirms CST.

/// One mappable object.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Object {
    /// 0x6040.
    Controlword,
    /// 0x6071, per mille of rated torque.
    TargetTorque,
    /// 0x6060.
    ModesOfOperation,
    /// 0x6041.
    Statusword,
    /// 0x6064, counts.
    PositionActual,
    /// 0x606C, counts/s.
    VelocityActual,
    /// 0x6077, per mille of rated torque.
    TorqueActual,
    /// 0x603F.
    ErrorCode,
    /// 0x6061.
    ModesDisplay,
}

/// Which PDO an object goes in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// RxPDO: MainDevice to drive.
    Rx,
    /// TxPDO: drive to MainDevice.
    Tx,
}

const ALL: [Object; 9] = [
    Object::Controlword,
    Object::TargetTorque,
    Object::ModesOfOperation,
    Object::Statusword,
    Object::PositionActual,
    Object::VelocityActual,
    Object::TorqueActual,
    Object::ErrorCode,
    Object::ModesDisplay,
];

/// The RxPDO of the shipped config.
pub const DEFAULT_RX: &[Object] = &[
    Object::Controlword,
    Object::TargetTorque,
    Object::ModesOfOperation,
];
/// The TxPDO of the shipped config.
pub const DEFAULT_TX: &[Object] = &[
    Object::Statusword,
    Object::PositionActual,
    Object::VelocityActual,
    Object::TorqueActual,
    Object::ErrorCode,
    Object::ModesDisplay,
];

impl Object {
    /// (index, bits, direction, name).
    fn spec(self) -> (u16, u8, Direction, &'static str) {
        use Direction::*;
        match self {
            Object::Controlword => (0x6040, 16, Rx, "controlword"),
            Object::TargetTorque => (0x6071, 16, Rx, "target-torque"),
            Object::ModesOfOperation => (0x6060, 8, Rx, "modes-of-operation"),
            Object::Statusword => (0x6041, 16, Tx, "statusword"),
            Object::PositionActual => (0x6064, 32, Tx, "position-actual"),
            Object::VelocityActual => (0x606c, 32, Tx, "velocity-actual"),
            Object::TorqueActual => (0x6077, 16, Tx, "torque-actual"),
            Object::ErrorCode => (0x603f, 16, Tx, "error-code"),
            Object::ModesDisplay => (0x6061, 8, Tx, "modes-display"),
        }
    }

    /// Object index.
    pub fn index(self) -> u16 {
        self.spec().0
    }

    /// Size, bytes.
    pub fn bytes(self) -> usize {
        usize::from(self.spec().1 / 8)
    }

    /// The PDO mapping entry (index, sub-index 0, bit length).
    pub fn mapping_entry(self) -> u32 {
        (u32::from(self.index()) << 16) | u32::from(self.spec().1)
    }

    /// The name in the config.
    pub fn name(self) -> &'static str {
        self.spec().3
    }
}

/// Parses a config list, checks the direction, duplicates and the objects the cycle needs.
pub fn parse_list(names: &[String], dir: Direction) -> Result<Vec<Object>, String> {
    let mut out = Vec::new();
    for n in names {
        let o = ALL.iter().copied().find(|o| o.name() == n).ok_or_else(|| {
            let known: Vec<_> = ALL
                .iter()
                .filter(|o| o.spec().2 == dir)
                .map(|o| o.name())
                .collect();
            format!("unknown object {n:?}; expected one of {}", known.join(", "))
        })?;
        if o.spec().2 != dir {
            return Err(format!("{n} does not go in this PDO"));
        }
        if out.contains(&o) {
            return Err(format!("{n} is mapped twice"));
        }
        out.push(o);
    }
    let needed: &[Object] = match dir {
        Direction::Rx => &[Object::Controlword, Object::TargetTorque],
        Direction::Tx => &[Object::Statusword, Object::PositionActual],
    };
    for o in needed {
        if !out.contains(o) {
            return Err(format!("must map {} (the cycle needs it)", o.name()));
        }
    }
    Ok(out)
}

/// Where each object sits in a PDO, bytes.
fn offset(list: &[Object], o: Object) -> Option<usize> {
    let i = list.iter().position(|x| *x == o)?;
    Some(list[..i].iter().map(|x| x.bytes()).sum())
}

/// The drive's inputs of one cycle.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Inputs {
    /// 0x6041.
    pub statusword: u16,
    /// 0x6064, counts.
    pub position: i32,
    /// 0x606C, counts/s (0 if not mapped).
    pub velocity: i32,
    /// 0x6077, per mille (0 if not mapped).
    pub torque: i16,
    /// 0x603F (0 if not mapped).
    pub error_code: u16,
    /// 0x6061 (0 if not mapped).
    pub mode: i8,
}

/// The MainDevice's outputs of one cycle.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Outputs {
    /// 0x6040.
    pub controlword: u16,
    /// 0x6071, per mille.
    pub target_torque: i16,
    /// 0x6060.
    pub mode: i8,
}

/// The byte layout of both PDOs (computed once at bring-up).
#[derive(Debug, Clone, Copy)]
pub struct Layout {
    rx: [Option<usize>; 3],
    tx: [Option<usize>; 6],
    rx_len: usize,
    tx_len: usize,
}

fn field<const N: usize>(buf: &[u8], at: Option<usize>) -> [u8; N] {
    let mut v = [0u8; N];
    if let Some(b) = at.and_then(|a| buf.get(a..a + N)) {
        v.copy_from_slice(b);
    }
    v
}

fn put(buf: &mut [u8], at: Option<usize>, v: &[u8]) {
    if let Some(b) = at.and_then(|a| buf.get_mut(a..a + v.len())) {
        b.copy_from_slice(v);
    }
}

impl Layout {
    /// The layout of the configured lists.
    pub fn new(rx: &[Object], tx: &[Object]) -> Self {
        let len = |l: &[Object]| l.iter().map(|o| o.bytes()).sum();
        Self {
            rx: DEFAULT_RX
                .iter()
                .map(|o| offset(rx, *o))
                .collect::<Vec<_>>()
                .try_into()
                .unwrap(),
            tx: DEFAULT_TX
                .iter()
                .map(|o| offset(tx, *o))
                .collect::<Vec<_>>()
                .try_into()
                .unwrap(),
            rx_len: len(rx),
            tx_len: len(tx),
        }
    }

    /// Bytes of outputs and inputs.
    pub fn lengths(&self) -> (usize, usize) {
        (self.rx_len, self.tx_len)
    }

    /// Decodes the inputs.
    pub fn inputs(&self, buf: &[u8]) -> Inputs {
        let t = &self.tx;
        Inputs {
            statusword: u16::from_le_bytes(field(buf, t[0])),
            position: i32::from_le_bytes(field(buf, t[1])),
            velocity: i32::from_le_bytes(field(buf, t[2])),
            torque: i16::from_le_bytes(field(buf, t[3])),
            error_code: u16::from_le_bytes(field(buf, t[4])),
            mode: i8::from_le_bytes(field(buf, t[5])),
        }
    }

    /// Encodes the outputs.
    pub fn write_outputs(&self, o: &Outputs, buf: &mut [u8]) {
        put(buf, self.rx[0], &o.controlword.to_le_bytes());
        put(buf, self.rx[1], &o.target_torque.to_le_bytes());
        put(buf, self.rx[2], &o.mode.to_le_bytes());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ethercat_pdo_lists_are_checked_and_laid_out_in_order() {
        let s = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let tx = parse_list(&s(&["position-actual", "statusword"]), Direction::Tx).unwrap();
        let rx = parse_list(&s(&["target-torque", "controlword"]), Direction::Rx).unwrap();
        let l = Layout::new(&rx, &tx);
        assert_eq!(l.lengths(), (4, 6));
        let i = l.inputs(&[0x10, 0, 0, 0, 0x37, 0]);
        assert_eq!((i.statusword, i.position), (0x37, 16));
        let mut out = [0u8; 4];
        l.write_outputs(
            &Outputs {
                controlword: 0x0f,
                target_torque: -2,
                mode: 10,
            },
            &mut out,
        );
        assert_eq!(out, [0xfe, 0xff, 0x0f, 0]);
        assert!(
            parse_list(&s(&["statusword"]), Direction::Rx)
                .unwrap_err()
                .contains("does not go")
        );
        assert!(
            parse_list(&s(&["statusword"]), Direction::Tx)
                .unwrap_err()
                .contains("position-actual")
        );
        assert!(
            parse_list(&s(&["statusword", "statusword"]), Direction::Tx)
                .unwrap_err()
                .contains("twice")
        );
    }
}
