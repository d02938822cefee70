//! The configuration shape of the seed-002 laws: tagged by `law`, strict about keys, and
//! refusing the ISMC gain calls.

use control::any_law::{AnyLaw, LawSpec};

#[test]
fn pfvsta_spec_parses_from_tagged_json_and_builds() {
    let text = r#"{"law":"pfvsta","k1":33,"k2":10000,"xi":0.5,"a":0.5,
        "h1":{"per_accel":0.01,"base":40},"h2":{"per_accel":0.01,"base":20}}"#;
    let spec: LawSpec = serde_json::from_str(text).unwrap();
    assert_eq!(spec.name(), "PFVSTA");
    let law = spec.build(1e-4, None).unwrap();
    assert!(matches!(law, AnyLaw::Sta(_)));
    let back: LawSpec = serde_json::from_str(&serde_json::to_string(&spec).unwrap()).unwrap();
    assert_eq!(back, spec);
}

#[test]
fn unknown_key_in_a_sta_spec_is_refused() {
    let text = r#"{"law":"cgsta","k2":1200,"h1":1500,"h2":80,"kappa":3}"#;
    let err = serde_json::from_str::<LawSpec>(text)
        .unwrap_err()
        .to_string();
    assert!(err.contains("kappa"), "{err}");
}

#[test]
fn ismc_spec_without_a_stage_model_is_refused() {
    let text = r#"{"law":"ismc","mode":"smc","kappa":100,"eps":0.005}"#;
    let spec: LawSpec = serde_json::from_str(text).unwrap();
    assert!(spec.build(2e-4, None).is_err());
    let model = control::models::seed000();
    assert!(spec.build(2e-4, Some(&model)).is_ok());
    assert!(
        spec.build(1e-4, Some(&model)).is_err(),
        "wrong sample time must be refused"
    );
}

#[test]
fn sta_and_vgpid_laws_refuse_ismc_gains() {
    let cg = r#"{"law":"cgsta","k2":1200,"h1":1500,"h2":80}"#;
    let pid = r#"{"law":"vgpid","kp":1.2e6,"ki":8e6,"kd":3e3,"dkp_ad":5e5,"dkp_other":2e5}"#;
    for text in [cg, pid] {
        let law = serde_json::from_str::<LawSpec>(text)
            .unwrap()
            .build(1e-4, None)
            .unwrap();
        assert!(law.ismc_gains().is_none());
        assert!(law.params().ismc().is_none());
        let e = law.params().with("kappa", 100.0).unwrap_err();
        assert!(e.0.contains("no parameter \"kappa\""), "{e}");
    }
}

#[test]
fn invalid_gains_are_refused_at_build() {
    let text = r#"{"law":"pfvsta","k1":33,"k2":10000,"xi":1.5,"a":0.5,
        "h1":{"per_accel":0.01,"base":40},"h2":{"per_accel":0.01,"base":20}}"#;
    let spec: LawSpec = serde_json::from_str(text).unwrap();
    assert!(spec.build(1e-4, None).is_err());
    let negative = r#"{"law":"cgsta","k2":1200,"h1":-1,"h2":80}"#;
    assert!(
        serde_json::from_str::<LawSpec>(negative)
            .unwrap()
            .build(1e-4, None)
            .is_err()
    );
}
