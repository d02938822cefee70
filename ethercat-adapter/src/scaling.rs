//! Units between the loop and the drive: encoder counts and metres, newtons and the target
//! torque in per mille of the rated torque; the force limit applied before the bus.

/// The scaling of one axis, from the config and the drive's rated torque (0x6076).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scaling {
    /// Encoder counts per metre (0x6064).
    pub counts_per_m: f64,
    /// Newtons per per mille of the target torque: rated torque (N·m) / 1000 × force
    /// constant (N per N·m).
    pub n_per_permille: f64,
    /// Largest force sent, N (a larger command is clamped to it).
    pub max_force_n: f64,
}

impl Scaling {
    /// From the rated torque in mN·m (0x6076) and the motor's force constant.
    pub fn new(
        counts_per_m: f64,
        rated_torque_mnm: u32,
        force_per_nm: f64,
        max_force_n: f64,
    ) -> Self {
        Self {
            counts_per_m,
            n_per_permille: f64::from(rated_torque_mnm) * 1e-6 * force_per_nm,
            max_force_n,
        }
    }

    /// Position actual (counts) in metres.
    pub fn position_m(&self, counts: i32) -> f64 {
        f64::from(counts) / self.counts_per_m
    }

    /// Target torque (per mille) for a force: clamped to the force limit and to the range
    /// of the object; a non-finite force is 0.
    pub fn torque_permille(&self, force_n: f64) -> i16 {
        if !force_n.is_finite() {
            return 0;
        }
        let f = force_n.clamp(-self.max_force_n, self.max_force_n);
        (f / self.n_per_permille)
            .round()
            .clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16
    }

    /// The force a torque (per mille) is, N.
    pub fn force_n(&self, permille: i16) -> f64 {
        f64::from(permille) * self.n_per_permille
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ethercat_scaling_limits_the_force_before_it_reaches_the_bus() {
        // 2 N·m rated, 100 N per N·m: 0.2 N per per mille.
        let s = Scaling::new(1e9, 2000, 100.0, 1000.0);
        assert_eq!(s.torque_permille(10.0), 50);
        assert_eq!(s.torque_permille(-10.0), -50);
        assert_eq!(s.torque_permille(1e6), 5000);
        assert_eq!(s.torque_permille(f64::NAN), 0);
        assert_eq!(s.position_m(1_500_000_000), 1.5);
        assert!((s.force_n(50) - 10.0).abs() < 1e-12);
        // A scale where the object's range is the tighter limit.
        let tiny = Scaling::new(1e9, 1, 1.0, 1e9);
        assert_eq!(tiny.torque_permille(1e9), i16::MAX);
    }
}
