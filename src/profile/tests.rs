use super::*;

#[test]
fn new_profile_round_trips() {
    let p = Profile::new_sim("SIM-S1", "stroke-1", ArmSide::Left).unwrap();
    assert_eq!(p.stimulation.max_pw_us, 600);
    let text = p.to_toml();
    assert_eq!(Profile::parse(&text, "x.toml").unwrap(), p);
}

#[test]
fn set_values() {
    let mut p = Profile::new_sim("SIM-S1", "stroke-1", ArmSide::Left).unwrap();
    p.set("stimulation.max_pw_us", "550").unwrap();
    p.set("arm", "right").unwrap();
    p.set("session.trajectory", "bell:40").unwrap();
    p.set("controller.gains.kp_us_per_deg", "1").unwrap();
    p.set("range_of_motion.max_deg", "100").unwrap();
    assert_eq!(p.stimulation.max_pw_us, 550);
    assert_eq!(p.arm, ArmSide::Right);
    assert_eq!(p.session.trajectory, "bell:40");
    assert_eq!(p.controller.gains["kp_us_per_deg"], 1.0);
    assert_eq!(p.range_of_motion.max_deg, 100.0);
    let before = p.clone();
    assert!(p.set("stimulation.max_pw_us", "1200").is_err());
    assert!(p.set("stimulation.bogus", "1").is_err());
    assert!(p.set("arm", "middle").is_err());
    assert_eq!(p, before);
}

#[test]
fn locate_finds_keys() {
    let t = "schema_version = 1\n[stimulation]\nrate = 1\nmax_pw_us = 5\n[session]\nx=1\n";
    assert_eq!(locate(t, "stimulation.max_pw_us"), 4);
    assert_eq!(locate(t, "session.iterations"), 5);
    assert_eq!(locate(t, "schema_version"), 1);
}

#[test]
fn the_longest_rest_defaults_to_three_rests_and_is_checked() {
    let mut p = Profile::new_sim("SIM-S1", "stroke-1", ArmSide::Left).unwrap();
    assert_eq!(p.session.max_rest_s, None);
    assert_eq!(p.session.longest_rest_s(), 45.0);
    p.set("session.max_rest_s", "30").unwrap();
    assert_eq!(p.session.longest_rest_s(), 30.0);
    // Written only when set, and read back.
    let text = p.to_toml();
    assert!(text.contains("max_rest_s = 30.0"), "{text}");
    assert_eq!(Profile::parse(&text, "x.toml").unwrap(), p);
    let before = p.clone();
    let e = p.set("session.max_rest_s", "10").unwrap_err().to_string();
    assert!(
        e.contains("max_rest_s") && e.contains("rest_s (15 s)"),
        "{e}"
    );
    assert_eq!(p, before);
}
