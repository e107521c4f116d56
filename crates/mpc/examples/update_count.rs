//! A few MPC updates of the A1 forward jump (stance before lift-off, as the `update` bench),
//! for instruction counts: `valgrind --tool=callgrind --toggle-collect='*JumpMpc*update*'
//! <binary> [N] [sto]` (N updates after 5 untimed ones; sto: true or false, default true).
//! `KAIROS_UPDATE_TRACE=1` prints each update's KKT error (to compare two builds' paths).

use kairos_mpc::{JumpMpc, JumpPattern, MpcSettings};

const URDF: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/a1/a1.urdf");

fn main() {
    let mut args = std::env::args().skip(1);
    let n: usize = args.next().map_or(20, |a| a.parse().expect("N"));
    let sto: bool = args
        .next()
        .map_or(true, |a| a.parse().expect("sto: true|false"));
    let model = kairos_rbd::Model::from_urdf_file(URDF, kairos_rbd::RootJoint::FreeFlyer).unwrap();
    let mut mpc = JumpMpc::new(model, MpcSettings::default()).unwrap();
    let mut q = mpc.q_ref().to_vec();
    q[2] += 0.02;
    let v = vec![0.0; 18];
    mpc.init(0.0, &q, &v).unwrap();
    let p = JumpPattern {
        sto,
        ..JumpPattern::forward(0.6)
    };
    mpc.request_jump(0.0, &p).unwrap();
    let trace = std::env::var("KAIROS_UPDATE_TRACE").is_ok_and(|v| v == "1");
    let mut t = 0.0;
    let mut sum = 0.0;
    for k in 0..n + 5 {
        t += 0.0025;
        mpc.update(t, &q, &v).unwrap();
        if trace {
            eprintln!("update {k}: kkt {:.17e}", mpc.info().kkt_error);
        }
        if k >= 5 {
            sum += mpc.info().kkt_error;
        }
    }
    println!(
        "{n} updates, sto {sto}, n_grids {}, sum of KKT errors {sum:.17e}",
        mpc.solver().n_grids()
    );
}
