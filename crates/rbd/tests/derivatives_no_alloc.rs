//! The derivative routines allocate nothing once their workspaces are built: counted by
//! kairos-testing's global allocator (this thread only).

use faer::Mat;
use kairos_rbd::*;
use kairos_testing::count_allocations as count;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

#[global_allocator]
static ALLOC: kairos_testing::CountingAlloc = kairos_testing::CountingAlloc;

#[test]
fn derivatives_do_not_allocate() {
    let urdf = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/a1/a1.urdf");
    for root in [RootJoint::FreeFlyer, RootJoint::Fixed] {
        let m = Model::from_urdf_file(urdf, root).unwrap();
        let nv = m.nv;
        let mut rng = StdRng::seed_from_u64(40);
        let mut q = vec![0.0; m.nq];
        random_configuration(&m, &mut rng, &mut q);
        let mut r = |s: f64| {
            (0..nv)
                .map(|_| rng.random_range(-s..s))
                .collect::<Vec<f64>>()
        };
        let (v, a, tau) = (r(2.0), r(5.0), r(20.0));
        let feet: Vec<FrameIndex> = ["FL_foot", "FR_foot", "RL_foot", "RR_foot"]
            .iter()
            .map(|n| m.frame_id(n).unwrap())
            .collect();
        let forces = vec![Vec3::new(1.0, 2.0, 30.0); 4];
        let p_ref = vec![Vec3::new(0.0, 0.0, -0.3); 4];
        let fext = vec![Force::new(Vec3::new(1.0, 0.0, 3.0), Vec3::ZERO); m.njoints];
        let mut d = Data::new(&m);
        let mut rd = RneaDerivatives::new(&m);
        let mut ad = AbaDerivatives::new(&m);
        let mut kd = KinematicsDerivatives::new(&m);
        let mut cw = CenterOfMassDerivatives::new(&m);
        let mut cd = ContactDynamicsDerivatives::new(&m, 4);
        let mut id = ImpulseDynamicsDerivatives::new(&m, 4);
        let (mut m1, mut m2, mut m3) = (
            Mat::<f64>::zeros(6, nv),
            Mat::<f64>::zeros(6, nv),
            Mat::<f64>::zeros(6, nv),
        );
        let (mut c1, mut c2, mut c3) = (
            Mat::<f64>::zeros(3, nv),
            Mat::<f64>::zeros(3, nv),
            Mat::<f64>::zeros(3, nv),
        );
        let mut all = || {
            rd.compute(&m, &mut d, &q, &v, &a);
            for rf in [ReferenceFrame::Local, ReferenceFrame::LocalWorldAligned] {
                let fx = ExternalForces::Frames {
                    frames: &feet,
                    forces: &forces,
                    rf,
                };
                rd.compute_with(&m, &mut d, &q, &v, &a, fx, true);
                cd.compute(
                    &m,
                    &mut d,
                    &q,
                    &v,
                    &a,
                    &tau,
                    &feet,
                    &forces,
                    &p_ref,
                    Baumgarte::default(),
                    rf,
                );
                id.compute(&m, &mut d, &q, &v, &a, &feet, &forces, rf);
            }
            rd.compute_with(&m, &mut d, &q, &v, &a, ExternalForces::Joint(&fext), true);
            assert!(ad.compute(&m, &mut d, &q, &v, &tau));
            assert!(ad.compute_fext(&m, &mut d, &q, &v, &tau, Some(&fext)));
            compute_forward_kinematics_derivatives(&m, &mut d, &mut kd, &q, &v, &a);
            for rf in [
                ReferenceFrame::Local,
                ReferenceFrame::LocalWorldAligned,
                ReferenceFrame::World,
            ] {
                frame_velocity_derivatives(&m, &d, &kd, feet[1], rf, m1.as_mut(), m2.as_mut());
                frame_acceleration_derivatives(
                    &m,
                    &d,
                    &kd,
                    feet[2],
                    rf,
                    m1.as_mut(),
                    m2.as_mut(),
                    m3.as_mut(),
                );
            }
            frame_classical_acceleration_derivatives(
                &m,
                &d,
                &kd,
                feet[3],
                ReferenceFrame::Local,
                c1.as_mut(),
                c2.as_mut(),
                c3.as_mut(),
            );
            center_of_mass_velocity_derivatives(&m, &d, &kd, &mut cw, c1.as_mut());
        };
        all(); // warm-up
        assert_eq!(
            count(&mut all),
            0,
            "{root:?}: allocations in derivative routines"
        );
    }
}
