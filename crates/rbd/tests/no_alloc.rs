//! No algorithm allocates once `Data` is built: counted by kairos-testing's
//! global allocator (this thread only).

use faer::Mat;
use kairos_rbd::*;
use kairos_testing::count_allocations as count;

#[global_allocator]
static ALLOC: kairos_testing::CountingAlloc = kairos_testing::CountingAlloc;

mod common;

#[test]
fn algorithms_do_not_allocate() {
    for m in common::models() {
        let mut d = Data::new(&m);
        let mut rng = common::rng(30);
        let q = common::random_q(&m, &mut rng);
        let q2 = common::random_q(&m, &mut rng);
        let v = common::random_vec(m.nv, 2.0, &mut rng);
        let a = common::random_vec(m.nv, 5.0, &mut rng);
        let tau = common::random_vec(m.nv, 20.0, &mut rng);
        let feet: Vec<FrameIndex> = ["FL_foot", "FR_foot", "RL_foot", "RR_foot"]
            .iter()
            .map(|n| m.frame_id(n).unwrap())
            .collect();
        let forces = vec![Vec3::new(1.0, 2.0, 30.0); 4];
        let p_ref = vec![Vec3::new(0.0, 0.0, -0.3); 4];
        let fext = vec![Force::ZERO; m.njoints];
        let mut j6 = Mat::<f64>::zeros(6, m.nv);
        let mut jnv = Mat::<f64>::zeros(m.nv, m.nv);
        let mut jin = Mat::<f64>::zeros(m.nv, 4);
        let (mut qo, mut vo, mut s) = (vec![0.0; m.nq], vec![0.0; m.nv], vec![0.0; m.nv]);
        let bg = Baumgarte::default();
        let mut all = || {
            forward_kinematics(&m, &mut d, &q);
            forward_kinematics_vel(&m, &mut d, &q, &v);
            forward_kinematics_acc(&m, &mut d, &q, &v, &a);
            update_frame_placements(&m, &mut d);
            for &f in &feet {
                let _ = frame_velocity(&m, &d, f, ReferenceFrame::Local);
                let _ = frame_classical_acceleration(&m, &d, f, ReferenceFrame::LocalWorldAligned);
            }
            compute_joint_jacobians(&m, &mut d, &q);
            frame_jacobian(
                &m,
                &d,
                feet[0],
                ReferenceFrame::LocalWorldAligned,
                j6.as_mut(),
            );
            compute_frame_jacobian(&m, &mut d, &q, feet[1], ReferenceFrame::Local, j6.as_mut());
            compute_joint_jacobians_time_variation(&m, &mut d, &q, &v);
            frame_jacobian_time_variation(&m, &d, feet[2], ReferenceFrame::World, j6.as_mut());
            let _ = center_of_mass_acc(&m, &mut d, &q, &v, &a);
            let _ = jacobian_center_of_mass(&m, &mut d, &q);
            let _ = rnea(&m, &mut d, &q, &v, &a);
            let _ = rnea_fext(&m, &mut d, &q, &v, &a, &fext);
            let _ = rnea_frame_forces(
                &m,
                &mut d,
                &q,
                &v,
                &a,
                &feet,
                &forces,
                ReferenceFrame::LocalWorldAligned,
            );
            let _ = non_linear_effects(&m, &mut d, &q, &v);
            let _ = compute_generalized_gravity(&m, &mut d, &q);
            let _ = crba(&m, &mut d, &q);
            let _ = compute_minverse(&m, &mut d, &q);
            let _ = aba(&m, &mut d, &q, &v, &tau);
            let _ = contact_dynamics(&m, &mut d, &q, &v, &tau, &feet, &p_ref, &bg);
            let _ = impulse_dynamics(&m, &mut d, &q, &v, &feet);
            integrate(&m, &q, &v, &mut qo);
            difference(&m, &q, &q2, &mut vo);
            interpolate(&m, &q, &q2, 0.3, &mut s, &mut qo);
            d_integrate(&m, &q, &v, ArgumentPosition::Arg0, jnv.as_mut());
            d_difference(&m, &q, &q2, ArgumentPosition::Arg1, jnv.as_mut());
            d_integrate_transport_in_place(&m, &q, &v, jin.as_mut(), ArgumentPosition::Arg1);
        };
        all(); // warm-up
        let n = count(&mut all);
        assert_eq!(n, 0, "{n} allocations inside the algorithms");
        // The counter works: building a Data allocates.
        assert!(count(|| drop(Data::new(&m))) > 0);
    }
}
