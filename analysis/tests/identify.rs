//! The thesis's own step logs (tests/fixtures/step-response): a second-order model without
//! dead time fits them about as well as the thesis reported (86.19 %, tfest), and one with a
//! dead time fits them clearly better, on the fitting log and on the validation log, with a
//! larger lag to preview than the 0.277 s of the thesis's G(s).

use convoy_analysis::identify::{StepLog, Structure, fit, nrmse_fit_percent};

fn log(name: &str) -> StepLog {
    let path = format!(
        "{}/tests/fixtures/step-response/{name}",
        env!("CARGO_MANIFEST_DIR")
    );
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    StepLog::parse(&text).unwrap_or_else(|e| panic!("{path}: {e}"))
}

#[test]
fn dead_time_explains_the_thesis_step_logs_better() {
    let (train, test) = (log("training_data"), log("test_data"));
    // The command went back to zero near 7.9 s in both logs.
    for l in [&train, &test] {
        let off = l.off_s.unwrap_or_default();
        assert!((7.0..8.5).contains(&off), "off at {off} s");
    }
    let score = |s: Structure| {
        let m = fit(&train, 0.5, s);
        let on = |l: &StepLog| nrmse_fit_percent(&l.v_mps, &m.response(&l.t_s, 0.5, l.off_s));
        (m, on(&train), on(&test))
    };
    let (plain, plain_fit, plain_val) = score(Structure {
        zero: false,
        dead_time: false,
    });
    let (delayed, delayed_fit, delayed_val) = score(Structure {
        zero: false,
        dead_time: true,
    });
    eprintln!(
        "2 poles: fit {plain_fit:.2} % (validation {plain_val:.2} %), lag {:.3} s; with dead time {:.3} s: fit {delayed_fit:.2} % (validation {delayed_val:.2} %), lag {:.3} s",
        plain.equivalent_lag_s(),
        delayed.dead_time_s,
        delayed.equivalent_lag_s()
    );
    assert!((80.0..92.0).contains(&plain_fit), "{plain_fit}");
    assert!(delayed_fit > plain_fit + 3.0 && delayed_val > plain_val + 3.0);
    assert!((0.1..0.4).contains(&delayed.dead_time_s), "{delayed:?}");
    assert!(delayed.equivalent_lag_s() > 0.277, "{delayed:?}");
    assert!((delayed.gain - 1.0).abs() < 0.1, "{delayed:?}");
}
