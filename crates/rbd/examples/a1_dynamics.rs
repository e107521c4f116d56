//! Load the A1, compute its dynamics at a standing pose and print a few quantities.
//!
//! `cargo run -p kairos-rbd --example a1_dynamics`

use faer::Mat;
use kairos_rbd::*;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = format!("{}/../../configs/a1/a1.urdf", env!("CARGO_MANIFEST_DIR"));
    let model = Model::from_urdf_file(path, RootJoint::FreeFlyer)?;
    let mut data = Data::new(&model);
    println!(
        "A1: nq = {}, nv = {}, mass = {:.3} kg",
        model.nq,
        model.nv,
        model.total_mass()
    );

    // Standing pose: trunk at 0.3 m, each leg (hip, thigh, calf) = (0, 0.67, -1.3).
    let mut q = vec![0.0; model.nq];
    neutral(&model, &mut q);
    q[2] = 0.3;
    for leg in 0..4 {
        q[7 + 3 * leg + 1] = 0.67;
        q[7 + 3 * leg + 2] = -1.3;
    }
    let v = vec![0.0; model.nv];
    let feet: Vec<FrameIndex> = ["FL_foot", "FR_foot", "RL_foot", "RR_foot"]
        .iter()
        .map(|n| model.frame_id(n))
        .collect::<Result<_, _>>()?;

    forward_kinematics(&model, &mut data, &q);
    update_frame_placements(&model, &mut data);
    for &f in &feet {
        println!("{:8} at {:?}", model.frames[f].name, data.omf[f].trans.0);
    }
    let g = compute_generalized_gravity(&model, &mut data, &q);
    println!("gravity torque on the base: {:?}", &g[..6]);

    // Feet held in place with zero joint torque: the legs give way, so the contact forces carry
    // only part of the weight and the trunk accelerates downwards.
    let p_ref: Vec<Vec3> = feet.iter().map(|&f| data.omf[f].trans).collect();
    let tau = vec![0.0; model.nv];
    let status = contact_dynamics(
        &model,
        &mut data,
        &q,
        &v,
        &tau,
        &feet,
        &p_ref,
        &Baumgarte::default(),
    );
    println!("contact dynamics: {status:?}");
    let fz: f64 = (0..4).map(|k| data.contact.lambda[3 * k + 2]).sum();
    println!(
        "vertical contact forces {fz:.3} N of {:.3} N weight; base acceleration {:?}",
        9.81 * model.total_mass(),
        &data.ddq[..3]
    );

    let mut j = Mat::<f64>::zeros(3, model.nv);
    compute_joint_jacobians(&model, &mut data, &q);
    frame_jacobian(
        &model,
        &data,
        feet[0],
        ReferenceFrame::LocalWorldAligned,
        j.as_mut(),
    );
    println!(
        "FL_foot LWA Jacobian (linear rows), leg columns: {:?}",
        (0..3)
            .map(|r| [j[(r, 6)], j[(r, 7)], j[(r, 8)]])
            .collect::<Vec<_>>()
    );
    Ok(())
}
