//! The named parameters of a running law (its gains), as a fixed-size `Copy` set: it is
//! checked off the real-time thread by the law's own rules ([`AnyLaw::check`]) and applied
//! by the loop at a cycle boundary ([`AnyLaw::apply`]) with every state of the law kept.
//!
//! What a change does, per law:
//! - ISMC: κ, ε replace the saturated integrator's level and boundary layer; C_fb's state,
//!   the integral of σ and the derivative's past are kept (as [`crate::ismc::Ismc::set_gains`]).
//! - The super-twisting family: `h1_*`, `h2_*` (and `h3`) are not part of the surface, so s
//!   and the fractional operator's memory are exactly those of the unchanged law; the
//!   integral ∫ h2 Φ2(s)/K̄ dt keeps its value (its past was integrated with the old h2), so
//!   at the first cycle the command moves by −Δh1(|r̈|)Φ1(s)/K̄ − ΔT Δh2(|r̈|)Φ2(s)/K̄ and no
//!   more. The surface's coefficients are fixed while the law runs: ξ sets the operator's
//!   weights (a new ξ is another operator, whose memory the old one does not hold); k1 only
//!   scales the operator's output and a only the inputs sig(e)^a it takes from then on (the
//!   stored past inputs would stay as they were), but [`crate::sta::Surface`] takes its
//!   coefficients at construction, so k1, k2 and a change in the config, as ξ does.
//! - VGPID: its gains are fixed when it is built.

use crate::any_law::AnyLaw;
use crate::ismc::{GainsError, IsmcGains};
use crate::sta::{AccelGain, Switching, check_switching};

/// The most parameters a law has (PFVSTA's eight).
pub const MAX_PARAMS: usize = 8;

/// One parameter of a law.
#[derive(Debug, PartialEq, Eq)]
pub struct ParamInfo {
    /// Its name (`kappa`, `h1_base`).
    pub name: &'static str,
    /// `None`: it changes at a cycle boundary, every state kept; else why it cannot, in one
    /// line for the operator.
    pub fixed: Option<&'static str>,
}

const fn live(name: &'static str) -> ParamInfo {
    ParamInfo { name, fixed: None }
}

const fn fixed(name: &'static str, why: &'static str) -> ParamInfo {
    ParamInfo {
        name,
        fixed: Some(why),
    }
}

const K1: ParamInfo = fixed(
    "k1",
    "k1 is fixed when the sliding surface is built: change it in the config and restart",
);
const K2: ParamInfo = fixed(
    "k2",
    "k2 is fixed when the sliding surface is built: change it in the config and restart",
);
const XI: ParamInfo = fixed(
    "xi",
    "xi sets the fractional operator's weights: change it in the config and restart",
);
const A: ParamInfo = fixed(
    "a",
    "a is fixed when the sliding surface is built: change it in the config and restart",
);

static ISMC: [ParamInfo; 2] = [live("kappa"), live("eps")];
/// PFVSTA and IFVSTA: the proposed surface and Φ1.
static PROPOSED: [ParamInfo; 8] = [
    K1,
    K2,
    XI,
    A,
    live("h1_per_accel"),
    live("h1_base"),
    live("h2_per_accel"),
    live("h2_base"),
];
/// CGSTA, LVGSTA, FCGSTA: the classic Φ1 with h3, a = 1 (a constant gain has per_accel 0).
static CLASSIC: [ParamInfo; 8] = [
    K1,
    K2,
    XI,
    live("h1_per_accel"),
    live("h1_base"),
    live("h2_per_accel"),
    live("h2_base"),
    live("h3"),
];
const VGPID_FIXED: &str =
    "VGPID's gains are fixed when it is built: change them in the config and restart";
static VGPID: [ParamInfo; 5] = [
    fixed("kp", VGPID_FIXED),
    fixed("ki", VGPID_FIXED),
    fixed("kd", VGPID_FIXED),
    fixed("dkp_ad", VGPID_FIXED),
    fixed("dkp_other", VGPID_FIXED),
];

/// The values of a law's parameters, by name. No allocation: it crosses into the loop.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LawParams {
    info: &'static [ParamInfo],
    values: [f64; MAX_PARAMS],
}

impl LawParams {
    fn new(info: &'static [ParamInfo], values: &[f64]) -> Self {
        let mut v = [0.0; MAX_PARAMS];
        v[..values.len()].copy_from_slice(values);
        Self { info, values: v }
    }

    /// Name and value of each parameter, in the law's order.
    pub fn iter(&self) -> impl Iterator<Item = (&'static ParamInfo, f64)> + '_ {
        self.info.iter().zip(self.values.iter().copied())
    }

    /// The value of `name`.
    pub fn get(&self, name: &str) -> Option<f64> {
        self.iter().find(|(p, _)| p.name == name).map(|(_, v)| v)
    }

    /// The set with `name` at `value`; an unknown name is refused with the law's names.
    pub fn with(mut self, name: &str, value: f64) -> Result<Self, GainsError> {
        let i = self
            .info
            .iter()
            .position(|p| p.name == name)
            .ok_or_else(|| {
                let names: Vec<_> = self.info.iter().map(|p| p.name).collect();
                GainsError(format!(
                    "no parameter {name:?} (this law has {})",
                    names.join(", ")
                ))
            })?;
        self.values[i] = value;
        Ok(self)
    }

    /// κ, ε if these are ISMC's.
    pub fn ismc(&self) -> Option<IsmcGains> {
        match self.info == ISMC.as_slice() {
            true => IsmcGains::new(self.values[0], self.values[1]).ok(),
            false => None,
        }
    }

    fn same_law(&self, other: &LawParams) -> bool {
        std::ptr::eq(self.info, other.info)
    }
}

impl From<IsmcGains> for LawParams {
    fn from(g: IsmcGains) -> Self {
        LawParams::new(&ISMC, &[g.kappa(), g.eps()])
    }
}

/// A parameter set the law's own rules accepted ([`AnyLaw::check`]): the only kind
/// [`AnyLaw::apply`] takes, so nothing unchecked reaches a running law.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CheckedParams(LawParams);

impl CheckedParams {
    /// The values.
    pub fn params(&self) -> &LawParams {
        &self.0
    }
}

/// A set the law refused: the parameter at fault and why.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamsRefused {
    /// The parameter.
    pub name: &'static str,
    /// Why, one line.
    pub why: GainsError,
}

impl AnyLaw {
    /// The parameters in force.
    pub fn params(&self) -> LawParams {
        match self {
            AnyLaw::Ismc(l) => l.gains().into(),
            AnyLaw::Sta(l) => {
                let p = l.params();
                let s = &p.surface;
                let (h1, h2) = (p.h1, p.h2);
                match p.switching {
                    Switching::Proposed => LawParams::new(
                        &PROPOSED,
                        &[
                            s.k1,
                            s.k2,
                            s.xi,
                            s.a,
                            h1.per_accel,
                            h1.base,
                            h2.per_accel,
                            h2.base,
                        ],
                    ),
                    Switching::Classic { h3 } => LawParams::new(
                        &CLASSIC,
                        &[
                            s.k1,
                            s.k2,
                            s.xi,
                            h1.per_accel,
                            h1.base,
                            h2.per_accel,
                            h2.base,
                            h3,
                        ],
                    ),
                }
            }
            AnyLaw::Vgpid(l) => {
                let p = l.params();
                LawParams::new(&VGPID, &[p.kp, p.ki, p.kd, p.dkp_ad, p.dkp_other])
            }
        }
    }

    /// The parameters in force, as checked: they passed the law's rules when it was built
    /// or when they were applied.
    pub fn params_in_force(&self) -> CheckedParams {
        CheckedParams(self.params())
    }

    /// Checks `new` by the law's own rules (its constructor's), off the real-time thread: a
    /// parameter fixed while the law runs must keep its value.
    pub fn check(&self, new: LawParams) -> Result<CheckedParams, ParamsRefused> {
        let now = self.params();
        let first = now.info.first().map_or("", |p| p.name);
        if !now.same_law(&new) {
            return Err(ParamsRefused {
                name: first,
                why: GainsError("these are not this law's parameters".into()),
            });
        }
        let diffs = || {
            now.iter()
                .zip(new.values)
                .filter(|((_, was), v)| was.to_bits() != v.to_bits())
                .map(|((p, _), _)| p)
        };
        let changed = diffs().next();
        if let Some((name, why)) = diffs().find_map(|p| p.fixed.map(|why| (p.name, why))) {
            return Err(ParamsRefused {
                name,
                why: GainsError(why.into()),
            });
        }
        let v = new.values;
        let checked = match self {
            AnyLaw::Ismc(_) => IsmcGains::new(v[0], v[1]).map(|_| ()).map_err(|why| {
                let kappa_ok = v[0].is_finite() && v[0] >= 0.0;
                ParamsRefused {
                    name: if kappa_ok { "eps" } else { "kappa" },
                    why,
                }
            }),
            AnyLaw::Sta(l) => {
                let (h1, h2, switching) = switching_of(l.params().switching, &new);
                check_switching(h1, h2, switching).map_err(|why| ParamsRefused {
                    name: changed.map_or(first, |p| p.name),
                    why,
                })
            }
            AnyLaw::Vgpid(_) => Ok(()),
        };
        checked.map(|()| CheckedParams(new))
    }

    /// Takes `params` from the next step on, every state kept (see the module's notes).
    /// No allocation; `false` (and nothing changed) for another law's parameters.
    pub fn apply(&mut self, params: CheckedParams) -> bool {
        let p = params.0;
        if !self.params().same_law(&p) {
            return false;
        }
        match self {
            AnyLaw::Ismc(l) => {
                if let Some(g) = p.ismc() {
                    l.set_gains(g);
                }
            }
            AnyLaw::Sta(l) => {
                let (h1, h2, switching) = switching_of(l.params().switching, &p);
                l.set_switching(h1, h2, switching);
            }
            // Every VGPID gain is fixed: a checked set is the one in force.
            AnyLaw::Vgpid(_) => {}
        }
        true
    }
}

/// h1, h2 and Φ1 of a super-twisting law's set (the tables above give their places).
fn switching_of(now: Switching, p: &LawParams) -> (AccelGain, AccelGain, Switching) {
    let v = &p.values;
    let gain = |i: usize| AccelGain {
        per_accel: v[i],
        base: v[i + 1],
    };
    match now {
        Switching::Proposed => (gain(4), gain(6), Switching::Proposed),
        Switching::Classic { .. } => (gain(3), gain(5), Switching::Classic { h3: v[7] }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::any_law::LawSpec;
    use crate::law::{Law, Setpoint};

    fn pfvsta() -> AnyLaw {
        let text = r#"{"law":"pfvsta","k1":33,"k2":10000,"xi":0.5,"a":0.5,
            "h1":{"per_accel":0.01,"base":40},"h2":{"per_accel":0.01,"base":20}}"#;
        serde_json::from_str::<LawSpec>(text)
            .unwrap()
            .build(1e-4, None)
            .unwrap()
    }

    /// A scan-like input: a reference with acceleration, a stage lagging it.
    fn input(k: usize) -> (Setpoint, f64) {
        let t = k as f64 * 1e-4;
        let sp = Setpoint {
            position_m: 0.01 * (20.0 * t).sin(),
            velocity_mps: 0.2 * (20.0 * t).cos(),
            accel_mps2: -4.0 * (20.0 * t).sin(),
        };
        (sp, sp.position_m - 2e-6 * (7.0 * t).cos())
    }

    #[test]
    fn pfvsta_names_its_eight_parameters_in_the_papers_order() {
        let p = pfvsta().params();
        let names: Vec<_> = p.iter().map(|(i, _)| i.name).collect();
        assert_eq!(
            names,
            [
                "k1",
                "k2",
                "xi",
                "a",
                "h1_per_accel",
                "h1_base",
                "h2_per_accel",
                "h2_base"
            ]
        );
        assert_eq!(p.get("h1_base"), Some(40.0));
        let e = p.with("kapa", 1.0).unwrap_err();
        assert!(
            e.0.contains("no parameter \"kapa\"") && e.0.contains("h2_base"),
            "{e}"
        );
    }

    #[test]
    fn an_h_change_keeps_the_surface_its_fractional_memory_and_the_integral() {
        let (mut kept, mut changed) = (pfvsta(), pfvsta());
        for k in 0..3000 {
            let (sp, y) = input(k);
            kept.step(&sp, y);
            changed.step(&sp, y);
        }
        let new = changed
            .params()
            .with("h1_base", 60.0)
            .and_then(|p| p.with("h2_per_accel", 0.02))
            .unwrap();
        let new = changed.check(new).unwrap();
        assert!(changed.apply(new));
        let AnyLaw::Sta(before) = kept.clone() else {
            unreachable!()
        };
        for k in 3000..6000 {
            let (sp, y) = input(k);
            let (a, b) = (kept.step(&sp, y), changed.step(&sp, y));
            // The surface, and so the fractional operator's memory, is the unchanged law's.
            assert_eq!(a.sliding.to_bits(), b.sliding.to_bits(), "s at {k}");
            assert_eq!(a.u_fb_n.to_bits(), b.u_fb_n.to_bits(), "u_eq at {k}");
            if k == 3000 {
                // The first cycle moves u by what the new h1, h2 imply on the same s and
                // the same integral, and no more (the bumpless criterion).
                let p = before.params();
                let (phi1, phi2) = p.switching.phi(b.sliding);
                let a_k = sp.accel_mps2.abs();
                let (dh1, dh2) = (20.0, 0.01 * a_k);
                let implied = -dh1 * phi1 / p.nominal.k - 1e-4 * dh2 * phi2 / p.nominal.k;
                let jump = b.u_n - a.u_n;
                assert!(implied.abs() > 1e-6, "the change shows: {implied}");
                assert!(
                    (jump - implied).abs() <= 1e-12 * a.u_n.abs().max(1.0),
                    "u moved {jump} V, the new gains imply {implied} V"
                );
            }
        }
    }

    #[test]
    fn surface_coefficients_and_vgpid_gains_are_refused_live_and_leave_the_law_as_it_was() {
        let law = pfvsta();
        for (name, value, why) in [
            ("xi", 0.6, "fractional operator's weights"),
            ("k1", 40.0, "change it in the config"),
            ("k2", 1e4 + 1.0, "change it in the config"),
            ("a", 0.6, "change it in the config"),
        ] {
            let e = law
                .check(law.params().with(name, value).unwrap())
                .unwrap_err();
            assert_eq!(e.name, name);
            assert!(e.why.0.contains(why), "{name}: {}", e.why);
        }
        let e = law
            .check(law.params().with("h1_base", -1.0).unwrap())
            .unwrap_err();
        assert_eq!(
            (e.name, e.why.0.as_str()),
            ("h1_base", "h1 and h2 must be finite and >= 0")
        );
        let pid = r#"{"law":"vgpid","kp":1.2e6,"ki":8e6,"kd":3e3,"dkp_ad":5e5,"dkp_other":2e5}"#;
        let pid = serde_json::from_str::<LawSpec>(pid)
            .unwrap()
            .build(1e-4, None)
            .unwrap();
        let e = pid
            .check(pid.params().with("kp", 1e6).unwrap())
            .unwrap_err();
        assert!(e.why.0.contains("VGPID's gains are fixed"), "{}", e.why);
        // Another law's set is refused and not applied.
        let mut other = pfvsta();
        assert!(other.check(pid.params()).is_err());
        assert!(!other.apply(pid.check(pid.params()).unwrap()));
        assert_eq!(other, pfvsta());
    }
}
