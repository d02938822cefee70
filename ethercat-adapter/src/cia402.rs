//! The CiA 402 drive state machine as the MainDevice walks it: from the statusword and
//! what the loop wants (its command Enabled, or safe), the controlword to send. Pure.

/// The drive's state, decoded from the statusword 0x6041.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DriveState {
    /// Not ready to switch on.
    NotReady,
    /// Switch on disabled.
    SwitchOnDisabled,
    /// Ready to switch on.
    ReadyToSwitchOn,
    /// Switched on.
    SwitchedOn,
    /// Operation enabled: the drive applies the target torque.
    OperationEnabled,
    /// Quick stop active.
    QuickStopActive,
    /// Fault reaction active.
    FaultReaction,
    /// Fault.
    Fault,
}

impl DriveState {
    /// Decodes a statusword (CiA 402 table "statusword bits").
    pub fn of(sw: u16) -> Self {
        use DriveState::*;
        match (sw & 0x4f, sw & 0x6f) {
            (0x00, _) => NotReady,
            (0x40, _) => SwitchOnDisabled,
            (0x0f, _) => FaultReaction,
            (0x08, _) => Fault,
            (_, 0x21) => ReadyToSwitchOn,
            (_, 0x23) => SwitchedOn,
            (_, 0x27) => OperationEnabled,
            (_, 0x07) => QuickStopActive,
            // Bit 3 is the fault bit whatever the rest says.
            _ if sw & 0x08 != 0 => Fault,
            _ => NotReady,
        }
    }

    /// The name a person reads in a log line.
    pub fn name(self) -> &'static str {
        use DriveState::*;
        match self {
            NotReady => "Not Ready To Switch On",
            SwitchOnDisabled => "Switch On Disabled",
            ReadyToSwitchOn => "Ready To Switch On",
            SwitchedOn => "Switched On",
            OperationEnabled => "Operation Enabled",
            QuickStopActive => "Quick Stop Active",
            FaultReaction => "Fault Reaction Active",
            Fault => "Fault",
        }
    }
}

/// Controlword commands (CiA 402 table "device control commands").
pub mod controlword {
    /// Shutdown: to Ready To Switch On.
    pub const SHUTDOWN: u16 = 0x06;
    /// Switch on: to Switched On.
    pub const SWITCH_ON: u16 = 0x07;
    /// Enable operation (also from Quick Stop Active).
    pub const ENABLE_OPERATION: u16 = 0x0f;
    /// Disable operation: Operation Enabled to Switched On.
    pub const DISABLE_OPERATION: u16 = 0x07;
    /// Disable voltage: to Switch On Disabled.
    pub const DISABLE_VOLTAGE: u16 = 0x00;
    /// Quick stop.
    pub const QUICK_STOP: u16 = 0x02;
    /// Fault reset (on its rising edge).
    pub const FAULT_RESET: u16 = 0x80;
}

/// What the drive does while the loop is not Enabled.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SafeAction {
    /// Quick stop from Operation Enabled (the drive stops on its quick-stop ramp or brake),
    /// then the power stage off.
    QuickStop,
    /// Disable operation: the power stage stays on, no torque (Switched On).
    Disable,
}

/// The controlword for the next cycle: `want_enabled` is whether the loop's command says
/// Enabled; `last_cw` the controlword sent last (a fault reset needs a rising edge).
pub fn controlword(state: DriveState, want_enabled: bool, safe: SafeAction, last_cw: u16) -> u16 {
    use DriveState::*;
    use controlword::*;
    if want_enabled {
        match state {
            // Fault reset on the edge: alternate 0 and the reset bit until it clears.
            Fault if last_cw & FAULT_RESET == 0 => FAULT_RESET,
            Fault | FaultReaction | NotReady => DISABLE_VOLTAGE,
            SwitchOnDisabled => SHUTDOWN,
            ReadyToSwitchOn => SWITCH_ON,
            SwitchedOn | OperationEnabled | QuickStopActive => ENABLE_OPERATION,
        }
    } else {
        match (state, safe) {
            (OperationEnabled | QuickStopActive, SafeAction::QuickStop) => QUICK_STOP,
            (SwitchOnDisabled | ReadyToSwitchOn | SwitchedOn, SafeAction::QuickStop) => {
                DISABLE_VOLTAGE
            }
            (OperationEnabled | SwitchedOn, SafeAction::Disable) => DISABLE_OPERATION,
            (SwitchOnDisabled | ReadyToSwitchOn, SafeAction::Disable) => SHUTDOWN,
            // A fault stays until the loop is enabled again (after the operator's reset).
            _ => DISABLE_VOLTAGE,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use DriveState::*;

    /// The drive of CiA 402 as far as these tests need it: the statusword a state shows.
    fn sw(s: DriveState) -> u16 {
        match s {
            NotReady => 0x00,
            SwitchOnDisabled => 0x40,
            ReadyToSwitchOn => 0x21,
            SwitchedOn => 0x33,
            OperationEnabled => 0x37,
            QuickStopActive => 0x17,
            FaultReaction => 0x1f,
            Fault => 0x08,
        }
    }

    #[test]
    fn ethercat_cia402_statuswords_decode_to_their_states() {
        for s in [
            NotReady,
            SwitchOnDisabled,
            ReadyToSwitchOn,
            SwitchedOn,
            OperationEnabled,
            QuickStopActive,
            FaultReaction,
            Fault,
        ] {
            assert_eq!(DriveState::of(sw(s)), s);
            // Manufacturer bits (8, 14, 15) and remote (9) do not change the state.
            assert_eq!(DriveState::of(sw(s) | 0xc300), s);
        }
    }

    #[test]
    fn ethercat_cia402_enable_walks_shutdown_switch_on_enable_operation() {
        let q = SafeAction::QuickStop;
        assert_eq!(
            controlword(SwitchOnDisabled, true, q, 0),
            controlword::SHUTDOWN
        );
        assert_eq!(
            controlword(ReadyToSwitchOn, true, q, 6),
            controlword::SWITCH_ON
        );
        assert_eq!(
            controlword(SwitchedOn, true, q, 7),
            controlword::ENABLE_OPERATION
        );
        assert_eq!(
            controlword(OperationEnabled, true, q, 15),
            controlword::ENABLE_OPERATION
        );
    }

    #[test]
    fn ethercat_cia402_fault_reset_is_an_edge_and_only_when_the_loop_wants_the_drive() {
        let q = SafeAction::QuickStop;
        assert_eq!(controlword(Fault, true, q, 0), controlword::FAULT_RESET);
        assert_eq!(controlword(Fault, true, q, 0x80), 0);
        assert_eq!(controlword(Fault, false, q, 0), 0);
    }

    #[test]
    fn ethercat_cia402_safe_is_quick_stop_or_disable_operation_as_configured() {
        assert_eq!(
            controlword(OperationEnabled, false, SafeAction::QuickStop, 15),
            controlword::QUICK_STOP
        );
        assert_eq!(
            controlword(OperationEnabled, false, SafeAction::Disable, 15),
            controlword::DISABLE_OPERATION
        );
        assert_eq!(controlword(SwitchedOn, false, SafeAction::Disable, 7), 7);
        assert_eq!(controlword(SwitchedOn, false, SafeAction::QuickStop, 7), 0);
    }
}
