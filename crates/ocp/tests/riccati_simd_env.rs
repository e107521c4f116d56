//! `KAIROS_SIMD` caps the kernel level picked by `Isa::detect` (read once per process, so
//! each case runs in a child process: this test binary re-run on the one test).

mod riccati_common;

use std::process::Command;

use kairos_ocp::riccati::{Isa, RiccatiSettings, RiccatiSolver, SIMD_ENV};
use riccati_common::{Spec, kinds, random_problem};

const EXPECT: &str = "KAIROS_TEST_SIMD_EXPECT";

fn child(val: &str, expect: Option<Isa>) -> bool {
    Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "kairos_simd_caps_the_detected_level",
            "--test-threads=1",
        ])
        .env(SIMD_ENV, val)
        .env(EXPECT, expect.map_or("panic".into(), |i| format!("{i:?}")))
        .output()
        .unwrap()
        .status
        .success()
}

#[test]
fn kairos_simd_caps_the_detected_level() {
    if let Ok(want) = std::env::var(EXPECT) {
        // child: the solver is built on the capped level
        let lq = random_problem(&Spec {
            nx: 4,
            nu: 2,
            kinds: kinds(&[3], &[]),
            sc: vec![],
            opt: vec![],
            dwell: false,
            sto_cost: false,
            seed: 1,
        });
        let r = RiccatiSolver::new(&lq, RiccatiSettings::default()).unwrap();
        assert_eq!(format!("{:?}", r.isa()), want);
        assert_eq!(format!("{:?}", Isa::detect()), want);
        return;
    }
    // the best supported level at or below the request
    let capped = |want: Isa| {
        Isa::ALL
            .into_iter()
            .skip_while(|&i| i != want)
            .find(|i| i.supported())
            .unwrap()
    };
    for (val, want) in [
        ("portable", Isa::Portable),
        ("avx2", capped(Isa::Avx2)),
        (" AVX512", capped(Isa::Avx512)),
    ] {
        assert!(
            child(val, Some(want)),
            "KAIROS_SIMD={val:?} should give {want:?}"
        );
        // and the check itself can fail: a wrong expectation fails the child
        let wrong = if want == Isa::Portable {
            Isa::Avx512
        } else {
            Isa::Portable
        };
        assert!(!child(val, Some(wrong)), "{val:?} vs {wrong:?}");
    }
    // an unknown value is refused at construction
    assert!(!child("sse9", Some(Isa::best())));
    assert_eq!(capped(Isa::Avx512), Isa::best());
}
