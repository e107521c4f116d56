#!/usr/bin/env python3
"""Write Pinocchio golden fixtures for crates/rbd.

Usage: python3 tools/golden/generate.py [--states 20] [--out crates/rbd/fixtures]

Needs the PyPI package `pin` (pip install pin). Writes one JSON file per model:
a1_free_flyer.json (A1 with a free-flyer root) and a1_fixed_base.json.
Joints and frames are recorded by name; Rust tests must map by name because
Pinocchio orders sibling subtrees its own way.

Conventions (Pinocchio): q = [p, quat (x, y, z, w), joints], v = [base linear, base angular
(body frame), joints]. Matrices are lists of rows. Spatial motion/force vectors are
[linear, angular]. Placements are {"R": 3x3 rows, "p": 3}.
"""

import argparse
import json
import os
import sys

import numpy as np
import pinocchio as pin

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.normpath(os.path.join(HERE, "..", ".."))
URDF = os.path.join(REPO, "configs", "a1", "a1.urdf")
FEET = ["FL_foot", "FR_foot", "RL_foot", "RR_foot"]
# Frames whose Jacobians and derivatives are stored (all frames would be tens of MB).
JAC_FRAMES = FEET + ["trunk"]
REFS = {
    "LOCAL": pin.ReferenceFrame.LOCAL,
    "WORLD": pin.ReferenceFrame.WORLD,
    "LOCAL_WORLD_ALIGNED": pin.ReferenceFrame.LOCAL_WORLD_ALIGNED,
}
DERIV_REFS = ["LOCAL", "LOCAL_WORLD_ALIGNED"]
# Baumgarte gains of the contact constraint (paper eq. 3: Kv = 2 alpha, Kp = beta^2),
# robotoc's A1 value baumgarte_time_step = 0.05 gives Kp = 1/dt^2, Kv = 2/dt.
KP = 400.0
KV = 40.0


def mat(a):
    a = np.asarray(a, dtype=float)
    if a.ndim == 1:
        return [float(x) for x in a]
    return [[float(x) for x in row] for row in a]


def se3(m):
    return {"R": mat(m.rotation), "p": mat(m.translation)}


def motion(mo):
    return mat(mo.vector)


def sym_upper(a):
    """Pinocchio fills only the upper triangle of M and Minv."""
    a = np.array(a)
    return np.triu(a) + np.triu(a, 1).T


def random_state(model, rng):
    q = np.zeros(model.nq)
    lo, hi = model.lowerPositionLimit, model.upperPositionLimit
    for j in range(1, model.njoints):
        jm = model.joints[j]
        iq, nq = jm.idx_q, jm.nq
        if jm.shortname() == "JointModelFreeFlyer":
            q[iq : iq + 3] = rng.uniform(-1.0, 1.0, 3)
            quat = rng.normal(size=4)
            q[iq + 3 : iq + 7] = quat / np.linalg.norm(quat)
        else:
            q[iq : iq + nq] = rng.uniform(lo[iq : iq + nq], hi[iq : iq + nq])
    v = rng.uniform(-2.0, 2.0, model.nv)
    a = rng.uniform(-5.0, 5.0, model.nv)
    tau = rng.uniform(-20.0, 20.0, model.nv)
    # Contact forces: 3D linear force at each foot origin, z mostly upward.
    forces = [rng.uniform([-30, -30, 0], [30, 30, 80]) for _ in FEET]
    # Desired foot positions for the Baumgarte term: near the current ones.
    return q, v, a, tau, forces


def fext_from_foot_forces(model, data, fids, forces, world_aligned):
    """Joint-local external forces for 3D forces applied at foot frame origins.

    world_aligned=False: force expressed in the foot LOCAL frame.
    world_aligned=True: force expressed in LOCAL_WORLD_ALIGNED (world axes at the foot).
    Requires updated frame placements.
    """
    fext = pin.StdVec_Force()
    for _ in range(model.njoints):
        fext.append(pin.Force.Zero())
    for fid, f in zip(fids, forces):
        fr = model.frames[fid]
        f = np.asarray(f)
        if world_aligned:
            f = data.oMf[fid].rotation.T @ f
        floc = pin.Force(f, np.zeros(3))
        fext[fr.parentJoint] = fext[fr.parentJoint] + fr.placement.act(floc)
    return fext


def state_record(model, data, rng):
    q, v, a, tau, forces = random_state(model, rng)
    fids = [model.getFrameId(n) for n in FEET]
    jac_fids = [model.getFrameId(n) for n in JAC_FRAMES]
    rec = {"q": mat(q), "v": mat(v), "a": mat(a), "tau": mat(tau), "foot_forces": mat(forces)}

    # Kinematics with (q, v, a).
    pin.forwardKinematics(model, data, q, v, a)
    pin.updateFramePlacements(model, data)
    rec["joint_placements"] = [se3(data.oMi[j]) for j in range(1, model.njoints)]
    rec["joint_velocities_local"] = [motion(data.v[j]) for j in range(1, model.njoints)]
    rec["joint_accelerations_local"] = [motion(data.a[j]) for j in range(1, model.njoints)]
    rec["frame_placements"] = [se3(data.oMf[f]) for f in range(model.nframes)]
    for rn, rf in REFS.items():
        rec["frame_velocity_" + rn] = [
            motion(pin.getFrameVelocity(model, data, f, rf)) for f in range(model.nframes)
        ]
        rec["frame_acceleration_" + rn] = [
            motion(pin.getFrameAcceleration(model, data, f, rf)) for f in range(model.nframes)
        ]
        rec["frame_classical_acceleration_" + rn] = [
            motion(pin.getFrameClassicalAcceleration(model, data, f, rf))
            for f in range(model.nframes)
        ]

    # Jacobians and their time variation.
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    # Joint Jacobians in WORLD only (the other frames are fixed transforms of it; frame
    # Jacobians below cover LOCAL and LOCAL_WORLD_ALIGNED).
    rec["joint_jacobian_WORLD"] = [
        mat(pin.getJointJacobian(model, data, j, REFS["WORLD"])) for j in range(1, model.njoints)
    ]
    for rn, rf in REFS.items():
        rec["frame_jacobian_" + rn] = [
            mat(pin.getFrameJacobian(model, data, f, rf)) for f in jac_fids
        ]
    pin.computeJointJacobiansTimeVariation(model, data, q, v)
    pin.updateFramePlacements(model, data)
    for rn, rf in REFS.items():
        rec["frame_jacobian_time_variation_" + rn] = [
            mat(pin.getFrameJacobianTimeVariation(model, data, f, rf)) for f in jac_fids
        ]

    # Centre of mass.
    pin.centerOfMass(model, data, q, v, a)
    rec["com"] = mat(data.com[0])
    rec["vcom"] = mat(data.vcom[0])
    rec["acom"] = mat(data.acom[0])
    rec["jcom"] = mat(pin.jacobianCenterOfMass(model, data, q))

    # Dynamics.
    rec["rnea"] = mat(pin.rnea(model, data, q, v, a))
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacements(model, data)
    fext_local = fext_from_foot_forces(model, data, fids, forces, world_aligned=False)
    fext_world = fext_from_foot_forces(model, data, fids, forces, world_aligned=True)
    rec["rnea_fext_local"] = mat(pin.rnea(model, data, q, v, a, fext_local))
    rec["rnea_fext_world_aligned"] = mat(pin.rnea(model, data, q, v, a, fext_world))
    rec["nle"] = mat(pin.nonLinearEffects(model, data, q, v))
    rec["gravity"] = mat(pin.computeGeneralizedGravity(model, data, q))
    M = sym_upper(pin.crba(model, data, q))
    rec["crba"] = mat(M)
    rec["aba"] = mat(pin.aba(model, data, q, v, tau))
    rec["aba_fext_local"] = mat(pin.aba(model, data, q, v, tau, fext_local))
    rec["minv"] = mat(sym_upper(pin.computeMinverse(model, data, q)))

    # Configuration space.
    q2, _, _, _, _ = random_state(model, rng)
    dq = rng.uniform(-1.0, 1.0, model.nv)
    rec["q2"] = mat(q2)
    rec["dq"] = mat(dq)
    rec["integrate"] = mat(pin.integrate(model, q, dq))
    rec["difference"] = mat(pin.difference(model, q, q2))
    rec["interpolate_0.3"] = mat(pin.interpolate(model, q, q2, 0.3))
    rec["d_integrate_dq"] = mat(pin.dIntegrate(model, q, dq, pin.ArgumentPosition.ARG0))
    rec["d_integrate_dv"] = mat(pin.dIntegrate(model, q, dq, pin.ArgumentPosition.ARG1))
    rec["d_difference_dq0"] = mat(pin.dDifference(model, q, q2, pin.ArgumentPosition.ARG0))
    rec["d_difference_dq1"] = mat(pin.dDifference(model, q, q2, pin.ArgumentPosition.ARG1))

    # Contact dynamics (paper eq. 5), own KKT solve from pin quantities:
    # feet are 3D point contacts, J = linear rows of the LOCAL_WORLD_ALIGNED frame Jacobian,
    # b = J_dot v (classical LWA acceleration at a = 0) + Kv J v + Kp (p - p_ref).
    # [M J^T; J 0] [a; -lambda] = [tau - h; -b]; lambda is the LWA force on the robot.
    h = np.array(pin.nonLinearEffects(model, data, q, v))
    pin.computeJointJacobians(model, data, q)
    pin.forwardKinematics(model, data, q, v, np.zeros(model.nv))
    pin.updateFramePlacements(model, data)
    J = np.vstack(
        [pin.getFrameJacobian(model, data, f, REFS["LOCAL_WORLD_ALIGNED"])[:3] for f in fids]
    )
    drift = np.concatenate(
        [
            pin.getFrameClassicalAcceleration(model, data, f, REFS["LOCAL_WORLD_ALIGNED"]).linear
            for f in fids
        ]
    )
    p = np.concatenate([data.oMf[f].translation for f in fids])
    p_ref = p + rng.uniform(-0.02, 0.02, p.size)
    b = drift + KV * (J @ v) + KP * (p - p_ref)
    nc = J.shape[0]
    K = np.block([[M, J.T], [J, np.zeros((nc, nc))]])
    sol = np.linalg.solve(K, np.concatenate([tau - h, -b]))
    rec["contact"] = {
        "p_ref": mat(p_ref.reshape(-1, 3)),
        "jacobian": mat(J),
        "drift": mat(drift),
        "a": mat(sol[: model.nv]),
        "lambda": mat(-sol[model.nv :].reshape(-1, 3)),
    }
    # Impulse dynamics (paper eq. 10): [M J^T; J 0] [dv; -Lambda] = [0; -J v].
    sol = np.linalg.solve(K, np.concatenate([np.zeros(model.nv), -(J @ v)]))
    rec["impulse"] = {
        "dv": mat(sol[: model.nv]),
        "impulse": mat(-sol[model.nv :].reshape(-1, 3)),
    }

    # RNEA derivatives (without and with foot forces).
    dq_, dv_, da_ = pin.computeRNEADerivatives(model, data, q, v, a)
    rec["rnea_derivatives"] = {"dtau_dq": mat(dq_), "dtau_dv": mat(dv_), "dtau_da": mat(sym_upper(da_))}
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacements(model, data)
    fext_local = fext_from_foot_forces(model, data, fids, forces, world_aligned=False)
    dq_, dv_, da_ = pin.computeRNEADerivatives(model, data, q, v, a, fext_local)
    rec["rnea_derivatives_fext_local"] = {"dtau_dq": mat(dq_), "dtau_dv": mat(dv_)}
    # ABA derivatives.
    dq_, dv_, dt_ = pin.computeABADerivatives(model, data, q, v, tau)
    rec["aba_derivatives"] = {"dddq_dq": mat(dq_), "dddq_dv": mat(dv_), "dddq_dtau": mat(sym_upper(dt_))}

    # Frame velocity/acceleration derivatives at the feet, LOCAL and LOCAL_WORLD_ALIGNED.
    # Not stored because they repeat other entries: dv_dv = da_da = frame Jacobian, and the
    # acceleration routine's dv_dq = the velocity routine's dv_dq.
    pin.computeForwardKinematicsDerivatives(model, data, q, v, a)
    fv, fa = {}, {}
    for rn in DERIV_REFS:
        rf = REFS[rn]
        fv[rn], fa[rn] = [], []
        for f in fids:
            dvq, dvv = pin.getFrameVelocityDerivatives(model, data, f, rf)
            d1, d2, d3, d4 = pin.getFrameAccelerationDerivatives(model, data, f, rf)
            assert np.allclose(dvv, d4) and np.allclose(d1, dvq)
            fv[rn].append({"dv_dq": mat(dvq)})
            fa[rn].append({"da_dq": mat(d2), "da_dv": mat(d3)})
    rec["frame_velocity_derivatives"] = fv
    rec["frame_acceleration_derivatives"] = fa
    # CoM velocity derivative w.r.t. q (needs the forward kinematics derivatives and the CoM).
    pin.centerOfMass(model, data, q, v)
    rec["vcom_dq"] = mat(pin.getCenterOfMassVelocityDerivatives(model, data))
    return rec


def model_record(model, label, nstates, seed):
    data = model.createData()
    rng = np.random.default_rng(seed)
    joints = []
    for j in range(1, model.njoints):
        jm = model.joints[j]
        joints.append(
            {
                "name": model.names[j],
                "type": jm.shortname(),
                "parent": model.names[model.parents[j]],
                "idx_q": int(jm.idx_q),
                "idx_v": int(jm.idx_v),
                "nq": int(jm.nq),
                "nv": int(jm.nv),
            }
        )
    frames = [
        {
            "name": f.name,
            "type": str(f.type).split(".")[-1],
            "parent_joint": model.names[f.parentJoint],
            "placement": se3(f.placement),
        }
        for f in model.frames
    ]
    states = [state_record(model, data, rng) for _ in range(nstates)]
    return {
        "meta": {
            "generator": "tools/golden/generate.py",
            "pinocchio_version": pin.__version__,
            "numpy_version": np.__version__,
            "model": label,
            "urdf": "configs/a1/a1.urdf",
            "seed": seed,
            "layout": "matrices are lists of rows; motions and forces are [linear, angular]",
            "contact": (
                "own KKT solve in numpy from pin quantities: 3D point contacts at the feet "
                "(order in 'contact_frames'), J = linear rows of the LOCAL_WORLD_ALIGNED frame "
                "Jacobian, b = Jdot v + Kv J v + Kp (p - p_ref) with Jdot v the LWA classical "
                "acceleration at a = 0; [M J^T; J 0][a; -lambda] = [tau - h; -b]; impulse: "
                "[M J^T; J 0][dv; -Lambda] = [0; -J v]"
            ),
            "foot_forces": (
                "3D forces at the foot frame origins; rnea_fext_local / aba_fext_local / "
                "rnea_derivatives_fext_local read them in the foot LOCAL frame, "
                "rnea_fext_world_aligned in LOCAL_WORLD_ALIGNED"
            ),
            "frame_derivatives": (
                "as returned by pin: in LOCAL_WORLD_ALIGNED pin differentiates the motion "
                "taken at the frame origin held fixed in the world, so the true derivative of "
                "the LWA velocity is dv_dq + [0; [w]x Jlin] with Jlin the LWA linear Jacobian "
                "rows (likewise [alpha]x Jlin for the acceleration)"
            ),
            "baumgarte_kp": KP,
            "baumgarte_kv": KV,
        },
        "nq": int(model.nq),
        "nv": int(model.nv),
        "gravity": mat(model.gravity.linear),
        "total_mass": float(pin.computeTotalMass(model)),
        "joints": joints,
        "frames": frames,
        "contact_frames": FEET,
        "jacobian_frames": JAC_FRAMES,
        "states": states,
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--states", type=int, default=20)
    ap.add_argument("--out", default=os.path.join(REPO, "crates", "rbd", "fixtures"))
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    models = [
        ("a1_free_flyer", pin.buildModelFromUrdf(URDF, pin.JointModelFreeFlyer()), 1),
        ("a1_fixed_base", pin.buildModelFromUrdf(URDF), 2),
    ]
    for label, model, seed in models:
        rec = model_record(model, label, args.states, seed)
        path = os.path.join(args.out, label + ".json")
        with open(path, "w") as fh:
            json.dump(rec, fh, separators=(",", ":"))
            fh.write("\n")
        print(f"{path}: {os.path.getsize(path) / 1e6:.2f} MB", file=sys.stderr)


if __name__ == "__main__":
    main()
