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
//!   more. Of the surface's coefficients, k1 scales the operator's output from the next
//!   cycle (s moves by Δk1·F at once; the operator's memory and its rate F(k) − F(k−1) are
//!   untouched), a shapes only the inputs sig(e)^a the operator takes from then on (the
//!   stored past keeps the old a), and the power term k2 sig(e)^{1/a} takes k2 and a at
//!   once; k1 > 0 needs the operator, so a surface built with k1 = 0 keeps it 0. ξ sets the
//!   operator's weights (a new ξ is another operator, whose memory the old one does not
//!   hold): it changes in the config.
//! - VGPID: its gains are fixed when it is built.

use crate::any_law::AnyLaw;
use crate::ismc::{GainsError, IsmcGains};
use crate::sta::{AccelGain, SurfaceParams, Switching};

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

const K1: ParamInfo = live("k1");
const K2: ParamInfo = live("k2");
const XI: ParamInfo = fixed(
    "xi",
    "xi sets the fractional operator's weights: change it in the config and restart",
);
const A: ParamInfo = live("a");
const H1_PER_ACCEL: ParamInfo = live("h1_per_accel");
const H1_BASE: ParamInfo = live("h1_base");
const H2_PER_ACCEL: ParamInfo = live("h2_per_accel");
const H2_BASE: ParamInfo = live("h2_base");

static ISMC: [ParamInfo; 2] = [live("kappa"), live("eps")];
/// PFVSTA and IFVSTA: the proposed surface and Φ1.
static PROPOSED: [ParamInfo; 8] = [K1, K2, XI, A, H1_PER_ACCEL, H1_BASE, H2_PER_ACCEL, H2_BASE];
/// CGSTA, LVGSTA, FCGSTA: the classic Φ1 with h3, a = 1 (a constant gain has per_accel 0).
static CLASSIC: [ParamInfo; 8] = [
    K1,
    K2,
    XI,
    H1_PER_ACCEL,
    H1_BASE,
    H2_PER_ACCEL,
    H2_BASE,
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
                let (surface, h1, h2, switching) = sta_of(l.params(), &new);
                l.check_live(surface, h1, h2, switching)
                    .map_err(|why| ParamsRefused {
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
                let (surface, h1, h2, switching) = sta_of(l.params(), &p);
                l.set_live(surface, h1, h2, switching);
            }
            // Every VGPID gain is fixed: a checked set is the one in force.
            AnyLaw::Vgpid(_) => {}
        }
        true
    }
}

/// The surface, h1, h2 and Φ1 of a super-twisting law's set (the tables above give their
/// places; a classic law's a is its own, 1).
fn sta_of(
    now: &crate::sta::StaParams,
    p: &LawParams,
) -> (SurfaceParams, AccelGain, AccelGain, Switching) {
    let v = &p.values;
    let gain = |i: usize| AccelGain {
        per_accel: v[i],
        base: v[i + 1],
    };
    let surface = |a: f64| SurfaceParams {
        k1: v[0],
        k2: v[1],
        xi: v[2],
        a,
    };
    match now.switching {
        Switching::Proposed => (surface(v[3]), gain(4), gain(6), Switching::Proposed),
        Switching::Classic { .. } => (
            surface(now.surface.a),
            gain(3),
            gain(5),
            Switching::Classic { h3: v[7] },
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::any_law::LawSpec;
    use crate::law::{Law, Setpoint};
    use crate::sta::sig;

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

    /// Runs `law` over the inputs `range`, changing it to `change` at the range's start.
    fn run_changed(
        law: &mut AnyLaw,
        range: std::ops::Range<usize>,
        change: &[(&str, f64)],
    ) -> Vec<crate::law::LawOutput> {
        let mut p = law.params();
        for (name, v) in change {
            p = p.with(name, *v).unwrap();
        }
        let checked = law.check(p).unwrap();
        assert!(law.apply(checked));
        range
            .map(|k| {
                let (sp, y) = input(k);
                law.step(&sp, y)
            })
            .collect()
    }

    #[test]
    fn a_k1_change_scales_the_operators_output_and_keeps_its_memory() {
        // The inputs do not depend on the law (open loop), and the operator's memory holds
        // sig(e)^a only, whatever k1: a law built with the new k1 from the start has the
        // memory the changed one must have kept, so s and u_eq are the same from the change.
        let (mut changed, mut unchanged) = (pfvsta(), pfvsta());
        let text = r#"{"law":"pfvsta","k1":50,"k2":10000,"xi":0.5,"a":0.5,
            "h1":{"per_accel":0.01,"base":40},"h2":{"per_accel":0.01,"base":20}}"#;
        let mut built = serde_json::from_str::<LawSpec>(text)
            .unwrap()
            .build(1e-4, None)
            .unwrap();
        for k in 0..3000 {
            let (sp, y) = input(k);
            for l in [&mut changed, &mut unchanged, &mut built] {
                l.step(&sp, y);
            }
        }
        let after = run_changed(&mut changed, 3000..4000, &[("k1", 50.0)]);
        for (i, k) in (3000..4000).enumerate() {
            let (sp, y) = input(k);
            let (b, u) = (built.step(&sp, y), unchanged.step(&sp, y));
            assert_eq!(after[i].sliding.to_bits(), b.sliding.to_bits(), "s at {k}");
            assert_eq!(after[i].u_fb_n.to_bits(), b.u_fb_n.to_bits(), "u_eq at {k}");
            assert!(after[i].sliding != u.sliding, "the change shows at {k}");
        }
    }

    #[test]
    fn an_a_change_shapes_only_the_inputs_the_operator_takes_from_then_on() {
        use crate::fractional::StreamingGl;
        let (k1, k2, a0, a1, dt) = (33.0, 1e4, 0.5, 0.7, 1e-4);
        let mut law = pfvsta();
        let mut op = StreamingGl::new(0.5, dt).unwrap();
        let mut e_prev = None;
        // s by the surface's definition, the operator fed sig(e)^a with a at each sample.
        let mut reference = |k: usize, a: f64| {
            let (sp, y) = input(k);
            let e = y - sp.position_m;
            let e_dot = e_prev.map_or(0.0, |p| (e - p) / dt);
            e_prev = Some(e);
            e_dot + k1 * op.step(sig(e, a)) + k2 * sig(e, 1.0 / a)
        };
        for k in 0..3000 {
            let (sp, y) = input(k);
            let s = law.step(&sp, y).sliding;
            assert!((s - reference(k, a0)).abs() <= 1e-12 * s.abs().max(1e-9));
        }
        let after = run_changed(&mut law, 3000..5000, &[("a", a1)]);
        for (i, k) in (3000..5000).enumerate() {
            let want = reference(k, a1);
            let s = after[i].sliding;
            assert!(
                (s - want).abs() <= 1e-9 * want.abs().max(1e-9),
                "s at {k}: {s} against {want}"
            );
        }
    }

    #[test]
    fn xi_a_fractional_term_the_law_lacks_and_vgpid_gains_are_refused_live() {
        let law = pfvsta();
        let e = law
            .check(law.params().with("xi", 0.6).unwrap())
            .unwrap_err();
        assert_eq!(e.name, "xi");
        assert!(
            e.why.0.contains("fractional operator's weights"),
            "{}",
            e.why
        );
        for (name, value, why) in [
            ("a", 1.2, "a must be in (0, 1]"),
            ("k1", -1.0, "k1, k2 must be finite and >= 0"),
        ] {
            let e = law
                .check(law.params().with(name, value).unwrap())
                .unwrap_err();
            assert_eq!(e.name, name);
            assert!(e.why.0.contains(why), "{name}: {}", e.why);
        }
        // LVGSTA's linear surface has no fractional operator: its k1 stays 0.
        let lvgsta = r#"{"law":"lvgsta","k2":300,"h1":{"per_accel":0.01,"base":40},
            "h2":{"per_accel":0.01,"base":20},"h3":5}"#;
        let lvgsta = serde_json::from_str::<LawSpec>(lvgsta)
            .unwrap()
            .build(1e-4, None)
            .unwrap();
        let e = lvgsta
            .check(lvgsta.params().with("k1", 1.0).unwrap())
            .unwrap_err();
        assert!(e.why.0.contains("built without"), "{}", e.why);
        assert!(
            lvgsta
                .check(lvgsta.params().with("k2", 400.0).unwrap())
                .is_ok()
        );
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
