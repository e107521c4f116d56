#![allow(missing_docs)]
#![allow(clippy::needless_range_loop)] // index arithmetic over blocks reads clearer
//! [`RobotModel`] for a `kairos_rbd::Model` with a list of point-contact frames.

use crate::contact::{ContactMask, MAX_CONTACTS};
use crate::robot::{ContactKinematics, EqLinearization, EqRows, RobotModel};
use faer::MatMut;
use kairos_rbd::joint_configuration::ArgumentPosition;
use kairos_rbd::{
    Baumgarte, ContactDynamicsDerivatives, Data, ExternalForces, FrameIndex,
    ImpulseDynamicsDerivatives, Model, Placements, ReferenceFrame, ResidualRows, Vec3,
    compute_frame_jacobian, compute_world_kinematics_derivatives, d_difference_row_major,
    d_difference_rows, d_integrate, difference, forward_kinematics, frame_jacobian, integrate,
    jacobian_center_of_mass, update_frame_placement, update_joint_jacobians,
};

/// A URDF model with its contact frames (in contact-index order).
#[derive(Clone, Debug)]
pub struct RbdRobot {
    pub model: Model,
    pub contact_frames: Vec<FrameIndex>,
    nu: usize,
}

/// Scratch of [`RbdRobot`].
pub struct RbdData {
    data: Data,
    /// The q (bit pattern) whose joint placements `data.limi, omi` hold; empty if unknown.
    /// The calls of one grid share a q: the first computes the placements, the others read
    /// them (every pass composes them the same way, so reading equals recomputing).
    placements_q: Vec<f64>,
    /// Per frame: `data.omf` holds its placement at `placements_q` (reset when that changes).
    omf_at_q: Vec<bool>,
    frames: [FrameIndex; MAX_CONTACTS],
    forces: [Vec3; MAX_CONTACTS],
    rots: [[[f64; 3]; 3]; MAX_CONTACTS],
    // Derivative workspaces (fast stage evaluation).
    cdd: ContactDynamicsDerivatives,
    idd: ImpulseDynamicsDerivatives,
    /// What `rnea` and `contact_kinematics` may take from the last sweep.
    memo: SweepMemo,
    zeros: Vec<f64>,
    /// 6 × nv frame Jacobian, row-major.
    j6: Vec<f64>,
}

impl RbdRobot {
    /// # Panics
    /// If more than [`MAX_CONTACTS`] frames are given.
    pub fn new(model: Model, contact_frames: Vec<FrameIndex>) -> Self {
        assert!(contact_frames.len() <= MAX_CONTACTS);
        let nu = if model.has_free_flyer() {
            model.nv - 6
        } else {
            model.nv
        };
        Self {
            model,
            contact_frames,
            nu,
        }
    }

    /// Looks the contact frames up by name.
    pub fn from_names(model: Model, names: &[&str]) -> Result<Self, kairos_rbd::ModelError> {
        let ids = names
            .iter()
            .map(|n| model.frame_id(n))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self::new(model, ids))
    }
}

impl RobotModel for RbdRobot {
    type Data = RbdData;
    fn new_data(&self) -> RbdData {
        RbdData {
            data: Data::new(&self.model),
            placements_q: Vec::with_capacity(self.model.nq),
            omf_at_q: vec![false; self.model.frames.len()],
            frames: [0; MAX_CONTACTS],
            forces: [Vec3::ZERO; MAX_CONTACTS],
            rots: [[[0.0; 3]; 3]; MAX_CONTACTS],
            cdd: ContactDynamicsDerivatives::new(&self.model, MAX_CONTACTS),
            idd: ImpulseDynamicsDerivatives::new(&self.model, MAX_CONTACTS),
            memo: SweepMemo::new(self.model.nq + 3 * self.model.nv + 3 * MAX_CONTACTS + 1),
            zeros: vec![0.0; self.model.nv],
            j6: vec![0.0; 6 * self.model.nv],
        }
    }
    fn nq(&self) -> usize {
        self.model.nq
    }
    fn nv(&self) -> usize {
        self.model.nv
    }
    fn nu(&self) -> usize {
        self.nu
    }
    fn floating_base(&self) -> bool {
        self.model.has_free_flyer()
    }
    fn n_contacts(&self) -> usize {
        self.contact_frames.len()
    }
    fn total_mass(&self) -> f64 {
        self.model.total_mass()
    }
    fn integrate(&self, q: &[f64], v: &[f64], out: &mut [f64]) {
        integrate(&self.model, q, v, out);
    }
    fn difference(&self, q0: &[f64], q1: &[f64], out: &mut [f64]) {
        difference(&self.model, q0, q1, out);
    }
    fn rnea(
        &self,
        d: &mut RbdData,
        q: &[f64],
        v: &[f64],
        a: &[f64],
        mask: ContactMask,
        f: &[f64],
        gravity: bool,
        tau: &mut [f64],
    ) {
        let mut n = 0;
        for c in mask.iter() {
            d.frames[n] = self.contact_frames[c];
            d.forces[n] = Vec3([f[3 * n], f[3 * n + 1], f[3 * n + 2]]);
            n += 1;
        }
        let tag = SweepMemo::tau_tag(mask, gravity);
        let parts = [q, v, a, &f[..3 * n]];
        if !d.memo.tau.holds(&parts, tag) {
            // World-frame RNEA with the sweep's arithmetic: equal to a sweep's τ at these
            // arguments, so a later hit returns what this miss would compute.
            let placements = d.placements_for(q);
            let fx = ExternalForces::Frames {
                frames: &d.frames[..n],
                forces: &d.forces[..n],
                rf: ReferenceFrame::Local,
            };
            d.cdd
                .rnea
                .compute_tau(&self.model, &mut d.data, q, v, a, fx, gravity, placements);
            d.placements_computed_at(q);
            d.memo.tau.set(&parts, tag, Source::Contact);
        }
        tau.copy_from_slice(match d.memo.tau.source {
            Source::Contact => &d.cdd.rnea.tau,
            Source::Impulse => &d.idd.rnea.tau,
        });
    }
    fn contact_kinematics(
        &self,
        d: &mut RbdData,
        q: &[f64],
        v: &[f64],
        a: &[f64],
        mask: ContactMask,
        out: &mut [ContactKinematics],
    ) {
        if mask.count() == 0 {
            return;
        }
        let at_rest = v.iter().chain(a).all(|x| *x == 0.0);
        let parts = [q, v, a];
        if !at_rest && !d.memo.kinematics.holds(&parts, 0) {
            // The world pass of the sweep's kinematics (the same sums), so a later hit
            // returns what this miss would compute.
            let placements = d.placements_for(q);
            compute_world_kinematics_derivatives(
                &self.model,
                &mut d.data,
                &mut d.cdd.kd,
                q,
                v,
                a,
                placements,
            );
            d.placements_computed_at(q);
            d.memo.kinematics.set(&parts, 0, Source::Contact);
        }
        self.ensure_placements(d, q);
        let kd = match d.memo.kinematics.source {
            Source::Contact => &d.cdd.kd,
            Source::Impulse => &d.idd.kd,
        };
        for c in mask.iter() {
            let fid = self.contact_frames[c];
            let m = frame_placement(&mut d.data, &mut d.omf_at_q, &self.model, fid);
            let k = &mut out[c];
            k.position = m.trans.0;
            k.rotation = m.rot.0;
            if at_rest {
                k.velocity = [0.0; 3];
                k.acceleration = [0.0; 3];
                continue;
            }
            let joint = self.model.frames[fid].parent_joint;
            let (vel, acc) =
                kd.frame_velocity_classical_acceleration(joint, &m, ReferenceFrame::Local);
            k.velocity = vel.lin.0;
            k.acceleration = acc.0;
        }
    }
    fn contact_placements(
        &self,
        d: &mut RbdData,
        q: &[f64],
        mask: ContactMask,
        out: &mut [ContactKinematics],
    ) {
        self.ensure_placements(d, q);
        for c in mask.iter() {
            let m = frame_placement(
                &mut d.data,
                &mut d.omf_at_q,
                &self.model,
                self.contact_frames[c],
            );
            out[c].position = m.trans.0;
            out[c].rotation = m.rot.0;
        }
    }
    fn frame_position(&self, d: &mut RbdData, q: &[f64], frame: usize) -> [f64; 3] {
        self.ensure_placements(d, q);
        frame_placement(&mut d.data, &mut d.omf_at_q, &self.model, frame)
            .trans
            .0
    }
    fn com(&self, d: &mut RbdData, q: &[f64]) -> [f64; 3] {
        self.ensure_placements(d, q);
        let mut c = [0.0; 3];
        let mut m = 0.0;
        for (i, y) in self.model.inertias.iter().enumerate().skip(1) {
            let p = d.data.omi[i].act_point(y.com);
            for a in 0..3 {
                c[a] += y.mass * p.0[a];
            }
            m += y.mass;
        }
        c.map(|x| x / m)
    }
    fn position_limits(&self) -> (&[f64], &[f64]) {
        let lo = &self.model.lower_position_limit;
        let hi = &self.model.upper_position_limit;
        (&lo[lo.len() - self.nu..], &hi[hi.len() - self.nu..])
    }
    fn velocity_limits(&self) -> &[f64] {
        let v = &self.model.velocity_limit;
        &v[v.len() - self.nu..]
    }
    fn effort_limits(&self) -> &[f64] {
        let v = &self.model.effort_limit;
        &v[v.len() - self.nu..]
    }

    fn d_difference(&self, q0: &[f64], q1: &[f64], wrt_q1: bool, out: &mut [f64]) {
        let (a, b) = if wrt_q1 {
            (None, Some(out))
        } else {
            (Some(out), None)
        };
        d_difference_row_major(&self.model, q0, q1, a, b);
    }
    fn d_difference_both(&self, q0: &[f64], q1: &[f64], dq0: &mut [f64], dq1: &mut [f64]) {
        d_difference_row_major(&self.model, q0, q1, Some(dq0), Some(dq1));
    }
    fn d_difference_rows(
        &self,
        q0: &[f64],
        q1: &[f64],
        dq0: Option<&mut [f64]>,
        rows: &mut [f64],
        ld: usize,
        col: usize,
        _scratch: &mut [f64],
    ) {
        d_difference_rows(&self.model, q0, q1, dq0, rows, ld, col);
    }
    fn d_integrate(&self, q: &[f64], v: &[f64], wrt_v: bool, out: &mut [f64]) {
        let nv = self.model.nv;
        let arg = if wrt_v {
            ArgumentPosition::Arg1
        } else {
            ArgumentPosition::Arg0
        };
        let m = MatMut::from_row_major_slice_mut(&mut out[..nv * nv], nv, nv);
        d_integrate(&self.model, q, v, arg, m);
    }
    fn lifted_linearization(
        &self,
        d: &mut RbdData,
        q: &[f64],
        v: &[f64],
        a: &[f64],
        mask: ContactMask,
        f: &[f64],
        kp: f64,
        kv: f64,
        p_ref: &[[f64; 3]],
        world_forces: bool,
        out: &mut EqLinearization,
    ) {
        let nv = self.model.nv;
        let n = self.stack_local(d, q, mask, f, world_forces);
        // The position error is in world axes, unlike rbd's Local residual: take kp = 0 there
        // and add kp·(p − p_ref) with ∂p/∂q = R·J_local below.
        let gains = Baumgarte { kp: 0.0, kv };
        let pr = [Vec3::ZERO; MAX_CONTACTS];
        let placements = d.placements_for(q);
        d.cdd.compute_with_placements(
            &self.model,
            &mut d.data,
            q,
            v,
            a,
            &d.zeros,
            &d.frames[..n],
            &d.forces[..n],
            &pr[..n],
            gains,
            ReferenceFrame::Local,
            placements,
        );
        d.placements_computed_at(q);
        d.memo.record_sweep(
            Source::Contact,
            [q, v, a],
            (!world_forces).then_some((f, mask, true)),
            n > 0,
        );
        let c = &d.cdd;
        out.nf = 3 * n;
        out.id.copy_from_slice(&c.id_residual);
        let outs = [
            &mut out.id_dq,
            &mut out.id_dv,
            &mut out.m,
            &mut out.c_dq,
            &mut out.c_dv,
            &mut out.jc,
        ];
        for (o, x) in outs.into_iter().zip(c.row_major()) {
            o[..x.len()].copy_from_slice(x);
        }
        self.world_force_terms(d, out, world_forces);
        for (k, ci) in mask.iter().enumerate() {
            let fr = &self.model.frames[d.frames[k]];
            let omf = d.data.omi[fr.parent_joint].compose(&fr.placement);
            let r = &omf.rot.0;
            let jl = &out.jc[3 * k * nv..];
            for x in 0..3 {
                let row = 3 * k + x;
                out.c[row] = d.cdd.contact_residual[row] + kp * (omf.trans.0[x] - p_ref[ci][x]);
                // Along the frame's dof chain (jl is zero elsewhere).
                let jm = &self.model.joints[fr.parent_joint];
                let mut j = if fr.parent_joint > 0 {
                    jm.idx_v + jm.nv() - 1
                } else {
                    usize::MAX
                };
                while j != usize::MAX {
                    out.c_dq[row * nv + j] +=
                        kp * (r[x][0] * jl[j] + r[x][1] * jl[nv + j] + r[x][2] * jl[2 * nv + j]);
                    j = self.model.parent_dof[j];
                }
            }
        }
    }
    fn lifted_linearization_rows(
        &self,
        d: &mut RbdData,
        q: &[f64],
        v: &[f64],
        a: &[f64],
        mask: ContactMask,
        f: &[f64],
        kp: f64,
        kv: f64,
        p_ref: &[[f64; 3]],
        world_forces: bool,
        out: &mut EqLinearization,
        mut rows: EqRows<'_>,
    ) {
        if world_forces {
            self.lifted_linearization(d, q, v, a, mask, f, kp, kv, p_ref, true, out);
            rows.write(out, true);
            return;
        }
        // As `lifted_linearization` (the same sums), the sweep and the contact rows writing
        // into `rows` directly.
        let nv = self.model.nv;
        let n = self.stack_local(d, q, mask, f, false);
        let gains = Baumgarte { kp: 0.0, kv };
        let pr = [Vec3::ZERO; MAX_CONTACTS];
        let placements = d.placements_for(q);
        let EqRows {
            buf,
            ld,
            cq,
            cv,
            ca,
            cf,
        } = rows;
        d.cdd.compute_into(
            &self.model,
            &mut d.data,
            q,
            v,
            a,
            &d.zeros,
            &d.frames[..n],
            &d.forces[..n],
            &pr[..n],
            gains,
            placements,
            ResidualRows {
                buf: &mut *buf,
                ld,
                id_row: 0,
                c_row: nv,
                cq,
                cv,
                ca,
                cf,
                world_kp: kp,
            },
        );
        d.placements_computed_at(q);
        d.memo
            .record_sweep(Source::Contact, [q, v, a], Some((f, mask, true)), n > 0);
        out.nf = 3 * n;
        out.id.copy_from_slice(&d.cdd.id_residual);
        // The world position error's ∂/∂q (kp R J) was added by the rows (`world_kp`).
        for (k, ci) in mask.iter().enumerate() {
            let omf = frame_placement(&mut d.data, &mut d.omf_at_q, &self.model, d.frames[k]);
            for x in 0..3 {
                let row = 3 * k + x;
                out.c[row] = d.cdd.contact_residual[row] + kp * (omf.trans.0[x] - p_ref[ci][x]);
            }
        }
    }
    fn impulse_linearization(
        &self,
        d: &mut RbdData,
        q: &[f64],
        v: &[f64],
        dv: &[f64],
        mask: ContactMask,
        lam: &[f64],
        world_forces: bool,
        out: &mut EqLinearization,
    ) {
        let n = self.stack_local(d, q, mask, lam, world_forces);
        d.idd.compute(
            &self.model,
            &mut d.data,
            q,
            v,
            dv,
            &d.frames[..n],
            &d.forces[..n],
            ReferenceFrame::Local,
        );
        d.placements_computed_at(q);
        d.memo.record_sweep(
            Source::Impulse,
            [q, &d.zeros, dv],
            (!world_forces).then_some((lam, mask, false)),
            false,
        );
        // The kinematics of the velocity rows: at (q, v + δv, 0), with the same sums.
        let kin = &mut d.memo.kinematics;
        kin.key.clear();
        kin.key.extend(q.iter().map(|x| x.to_bits()));
        kin.key
            .extend(v.iter().zip(dv).map(|(x, y)| (x + y).to_bits()));
        kin.key.extend(d.zeros.iter().map(|x| x.to_bits()));
        kin.key.push(0);
        kin.source = Source::Impulse;
        let c = &d.idd;
        out.nf = 3 * n;
        out.id.copy_from_slice(&c.impulse_residual);
        out.c[..3 * n].copy_from_slice(&c.velocity_residual[..3 * n]);
        copy_rm(c.impulse_dq(), &mut out.id_dq);
        out.id_dv.fill(0.0);
        copy_rm(c.impulse_ddv(), &mut out.m);
        copy_rm(c.velocity_dq(), &mut out.c_dq);
        copy_rm(c.velocity_dv(), &mut out.c_dv);
        copy_rm(c.velocity_dv(), &mut out.jc);
        self.world_force_terms(d, out, world_forces);
    }
    fn contact_jacobians(
        &self,
        d: &mut RbdData,
        q: &[f64],
        mask: ContactMask,
        lin_world: &mut [f64],
        ang_local: &mut [f64],
        kin: &mut [ContactKinematics],
    ) {
        self.contact_jacobians_impl(d, q, mask, Some(lin_world), ang_local, kin);
    }
    fn contact_angular_jacobians(
        &self,
        d: &mut RbdData,
        q: &[f64],
        mask: ContactMask,
        ang_local: &mut [f64],
        kin: &mut [ContactKinematics],
        _lin_scratch: &mut [f64],
    ) {
        self.contact_jacobians_impl(d, q, mask, None, ang_local, kin);
    }
    fn frame_position_jacobian(
        &self,
        d: &mut RbdData,
        q: &[f64],
        frame: usize,
        out: &mut [f64],
    ) -> [f64; 3] {
        let nv = self.model.nv;
        compute_frame_jacobian(
            &self.model,
            &mut d.data,
            q,
            frame,
            ReferenceFrame::LocalWorldAligned,
            MatMut::from_row_major_slice_mut(&mut d.j6, 6, nv),
        );
        d.placements_computed_at(q);
        out[..3 * nv].copy_from_slice(&d.j6[..3 * nv]);
        d.data.omf[frame].trans.0
    }
    fn com_jacobian(&self, d: &mut RbdData, q: &[f64], out: &mut [f64]) -> [f64; 3] {
        let nv = self.model.nv;
        let jc = jacobian_center_of_mass(&self.model, &mut d.data, q);
        for r in 0..3 {
            for j in 0..nv {
                out[r * nv + j] = jc[(r, j)];
            }
        }
        d.placements_computed_at(q);
        d.data.com[0].0
    }
}

/// The bit patterns of `x` (what `f64::to_bits` gives for each entry), without a copy.
fn bits(x: &[f64]) -> &[u64] {
    // SAFETY: f64 and u64 have the same size and alignment, and every bit pattern is a valid
    // u64; the slice borrows `x`.
    unsafe { std::slice::from_raw_parts(x.as_ptr().cast::<u64>(), x.len()) }
}

/// The world placement of a frame at the placements in `data` (those at `RbdData::placements_q`):
/// `data.omf` if `omf_at_q` says it was computed there already, else computed (the same values).
fn frame_placement(
    data: &mut Data,
    omf_at_q: &mut [bool],
    model: &Model,
    fid: FrameIndex,
) -> kairos_rbd::SE3 {
    if omf_at_q[fid] {
        return data.omf[fid];
    }
    omf_at_q[fid] = true;
    update_frame_placement(model, data, fid)
}

/// Which workspace holds a memoized result.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Source {
    Contact,
    Impulse,
}

/// The arguments (bit patterns, then a tag) of one memoized result; an empty key holds nothing.
struct MemoEntry {
    key: Vec<u64>,
    source: Source,
}

impl MemoEntry {
    fn new(cap: usize) -> Self {
        Self {
            key: Vec::with_capacity(cap),
            source: Source::Contact,
        }
    }
    fn holds(&self, parts: &[&[f64]], tag: u64) -> bool {
        let n: usize = parts.iter().map(|p| p.len()).sum();
        if self.key.len() != n + 1 || self.key[n] != tag {
            return false;
        }
        let mut at = 0;
        parts.iter().all(|p| {
            let k = &self.key[at..at + p.len()];
            at += p.len();
            k == bits(p)
        })
    }
    /// Whether the key's first part is `x`.
    fn starts_with(&self, x: &[f64]) -> bool {
        self.key.len() > x.len() && self.key[..x.len()] == *bits(x)
    }
    fn set(&mut self, parts: &[&[f64]], tag: u64, source: Source) {
        self.key.clear();
        for p in parts {
            self.key.extend_from_slice(bits(p));
        }
        self.key.push(tag);
        self.source = source;
    }
    fn clear(&mut self) {
        self.key.clear();
    }
}

/// The residual values a derivative sweep computes on the way: τ (RNEA with the contact
/// forces) and the world kinematics of every joint, with the arguments they belong to, so
/// that `rnea` and `contact_kinematics` at the same arguments copy them instead of running
/// their own pass. Their own passes use the sweep's arithmetic, so hit and miss give the
/// same bits (the cache tests below check it).
struct SweepMemo {
    /// `(q, v, a, f)` and [`Self::tau_tag`].
    tau: MemoEntry,
    /// `(q, v, a)`, tag 0.
    kinematics: MemoEntry,
}

impl SweepMemo {
    fn new(cap: usize) -> Self {
        Self {
            tau: MemoEntry::new(cap),
            kinematics: MemoEntry::new(cap),
        }
    }
    fn tau_tag(mask: ContactMask, gravity: bool) -> u64 {
        ((mask.0 as u64) << 1) | gravity as u64
    }
    /// A sweep at `(q, v, a)` in `source`: its τ belongs to `forces` (LOCAL, with the mask and
    /// gravity flag) if given, its kinematics to `(q, v, a)` if `kinematics`.
    fn record_sweep(
        &mut self,
        source: Source,
        [q, v, a]: [&[f64]; 3],
        forces: Option<(&[f64], ContactMask, bool)>,
        kinematics: bool,
    ) {
        match forces {
            Some((f, mask, gravity)) => {
                let n = 3 * mask.count();
                self.tau
                    .set(&[q, v, a, &f[..n]], Self::tau_tag(mask, gravity), source);
            }
            None => self.tau.clear(),
        }
        if kinematics {
            self.kinematics.set(&[q, v, a], 0, source);
        } else {
            self.kinematics.clear();
        }
    }
}

impl RbdData {
    fn has_placements_at(&self, q: &[f64]) -> bool {
        bits(&self.placements_q) == bits(q)
    }
    fn placements_for(&self, q: &[f64]) -> Placements {
        if self.has_placements_at(q) {
            Placements::InData
        } else {
            Placements::Compute
        }
    }
    /// Records that `data.limi, omi` now hold the placements at q.
    fn placements_computed_at(&mut self, q: &[f64]) {
        if !self.has_placements_at(q) {
            self.placements_q.clear();
            self.placements_q.extend_from_slice(q);
            self.omf_at_q.fill(false);
        }
    }
}

impl RbdRobot {
    /// Joint placements at q in `d.data`, computed unless already there.
    fn ensure_placements(&self, d: &mut RbdData, q: &[f64]) {
        if !d.has_placements_at(q) {
            forward_kinematics(&self.model, &mut d.data, q);
            d.placements_computed_at(q);
        }
    }

    /// [`RobotModel::contact_jacobians`], the linear rows only if `lin_world` is given.
    fn contact_jacobians_impl(
        &self,
        d: &mut RbdData,
        q: &[f64],
        mask: ContactMask,
        mut lin_world: Option<&mut [f64]>,
        ang_local: &mut [f64],
        kin: &mut [ContactKinematics],
    ) {
        if mask.count() == 0 {
            return;
        }
        let nv = self.model.nv;
        self.ensure_placements(d, q);
        // The world columns depend on q only: a sweep's at q, else computed (the same values).
        let from_sweep = d.memo.kinematics.starts_with(q);
        if !from_sweep {
            update_joint_jacobians(&self.model, &mut d.data);
        }
        for (k, c) in mask.iter().enumerate() {
            let fid = self.contact_frames[c];
            let m = frame_placement(&mut d.data, &mut d.omf_at_q, &self.model, fid);
            let columns = match (from_sweep, d.memo.kinematics.source) {
                (true, Source::Contact) => &d.cdd.kd.j,
                (true, Source::Impulse) => &d.idd.kd.j,
                (false, _) => &d.data.j,
            };
            let joint = self.model.frames[fid].parent_joint;
            // From the world columns J_j of the supporting dofs: the frame origin's velocity
            // J_j,lin + J_j,ang × p (world axes) and Rᵀ J_j,ang (local axes); zero elsewhere.
            let rows = 3 * k * nv..(3 * k + 3) * nv;
            if let Some(lin) = lin_world.as_deref_mut() {
                lin[rows.clone()].fill(0.0);
            }
            ang_local[rows].fill(0.0);
            let jm = &self.model.joints[joint];
            let mut j = if joint > 0 {
                jm.idx_v + jm.nv() - 1
            } else {
                usize::MAX
            };
            while j != usize::MAX {
                let jw = &columns[j];
                let ang = m.rot.tr_mul_vec(jw.ang);
                for x in 0..3 {
                    ang_local[(3 * k + x) * nv + j] = ang.0[x];
                }
                if let Some(lw) = lin_world.as_deref_mut() {
                    let lin = jw.lin + jw.ang.cross(m.trans);
                    for x in 0..3 {
                        lw[(3 * k + x) * nv + j] = lin.0[x];
                    }
                }
                j = self.model.parent_dof[j];
            }
            kin[c].position = m.trans.0;
            kin[c].rotation = m.rot.0;
        }
    }

    /// Frames and LOCAL forces (`Rᵀ f` if f is world-aligned) of the contacts in `mask` into the
    /// scratch (with the rotations at q if world-aligned); returns their count.
    fn stack_local(
        &self,
        d: &mut RbdData,
        q: &[f64],
        mask: ContactMask,
        f: &[f64],
        world: bool,
    ) -> usize {
        if !world {
            let mut n = 0;
            for c in mask.iter() {
                d.frames[n] = self.contact_frames[c];
                d.forces[n] = Vec3([f[3 * n], f[3 * n + 1], f[3 * n + 2]]);
                n += 1;
            }
            return n;
        }
        self.ensure_placements(d, q);
        let mut n = 0;
        for c in mask.iter() {
            let fid = self.contact_frames[c];
            let fr = &self.model.frames[fid];
            let r = d.data.omi[fr.parent_joint].compose(&fr.placement).rot.0;
            d.frames[n] = fid;
            d.rots[n] = r;
            let fw = [f[3 * n], f[3 * n + 1], f[3 * n + 2]];
            let mut fl = [0.0; 3];
            for a in 0..3 {
                fl[a] = r[0][a] * fw[0] + r[1][a] * fw[1] + r[2][a] * fw[2];
            }
            d.forces[n] = Vec3(fl);
            n += 1;
        }
        n
    }

    /// With world-aligned forces, `f_local = Rᵀ f` depends on q: `∂f_l/∂q = [f_l]× J_ang`, so
    /// `∂ID/∂q −= J_lᵀ [f_l]× J_ang`; and `∂ID/∂f = −(R J_l)ᵀ`. Needs `data.omi` at q.
    fn world_force_terms(&self, d: &mut RbdData, out: &mut EqLinearization, world: bool) {
        let nv = self.model.nv;
        let n = out.nf / 3;
        if !world {
            out.jf[..3 * n * nv].copy_from_slice(&out.jc[..3 * n * nv]);
            return;
        }
        update_joint_jacobians(&self.model, &mut d.data);
        for k in 0..n {
            frame_jacobian(
                &self.model,
                &d.data,
                d.frames[k],
                ReferenceFrame::Local,
                MatMut::from_row_major_slice_mut(&mut d.j6, 6, nv),
            );
            let fl = d.forces[k].0;
            let r = d.rots[k];
            let jl = &out.jc[3 * k * nv..(3 * k + 3) * nv];
            // a = [f_l]× J_ang (3 × nv) into the linear rows of j6 (no longer needed).
            for j in 0..nv {
                let w = [d.j6[3 * nv + j], d.j6[4 * nv + j], d.j6[5 * nv + j]];
                d.j6[j] = fl[1] * w[2] - fl[2] * w[1];
                d.j6[nv + j] = fl[2] * w[0] - fl[0] * w[2];
                d.j6[2 * nv + j] = fl[0] * w[1] - fl[1] * w[0];
            }
            for i in 0..nv {
                let (j0, j1, j2) = (jl[i], jl[nv + i], jl[2 * nv + i]);
                if j0 == 0.0 && j1 == 0.0 && j2 == 0.0 {
                    continue;
                }
                let row = &mut out.id_dq[i * nv..(i + 1) * nv];
                for j in 0..nv {
                    row[j] -= j0 * d.j6[j] + j1 * d.j6[nv + j] + j2 * d.j6[2 * nv + j];
                }
            }
            for x in 0..3 {
                let row = (3 * k + x) * nv;
                for j in 0..nv {
                    out.jf[row + j] =
                        r[x][0] * jl[j] + r[x][1] * jl[nv + j] + r[x][2] * jl[2 * nv + j];
                }
            }
        }
    }
}

/// Copies a matrix into a row-major slice (a transpose of column-major data).
fn copy_rm(m: faer::MatRef<'_, f64>, out: &mut [f64]) {
    let (nr, nc) = (m.nrows(), m.ncols());
    if m.col_stride() == 1 {
        for (i, o) in out[..nr * nc].chunks_exact_mut(nc.max(1)).enumerate() {
            let row = m.row(i).try_as_row_major().expect("unit column stride");
            o.copy_from_slice(row.as_slice());
        }
        return;
    }
    if m.row_stride() == 1 && m.col_stride() >= 0 && nr > 0 && nc > 0 {
        let dst = faer::MatMut::from_column_major_slice_mut(&mut out[..nr * nc], nc, nr);
        crate::riccati::kernels::transpose_into(crate::riccati::Isa::detect(), dst, m);
        return;
    }
    for i in 0..nr {
        for j in 0..nc {
            out[i * nc + j] = m[(i, j)];
        }
    }
}

#[cfg(test)]
mod tests {
    //! The placements cache of [`RbdData`]: every call gives bit-identical results on data
    //! last used at another configuration (a miss) or at the same one (a hit) as on fresh data.

    use super::*;
    use kairos_rbd::RootJoint;

    const URDF: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../configs/a1/a1.urdf");
    const FEET: [&str; 4] = ["FL_foot", "FR_foot", "RL_foot", "RR_foot"];

    struct Lcg(u64);
    impl Lcg {
        fn uniform(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            2.0 * ((self.0 >> 11) as f64 / (1u64 << 53) as f64) - 1.0
        }
        fn vec(&mut self, n: usize, s: f64) -> Vec<f64> {
            (0..n).map(|_| s * self.uniform()).collect()
        }
    }

    struct State {
        q: Vec<f64>,
        v: Vec<f64>,
        a: Vec<f64>,
        f: Vec<f64>,
    }

    fn state(r: &RbdRobot, rng: &mut Lcg) -> State {
        let mut q0 = vec![0.0; r.nq()];
        q0[6] = 1.0;
        let mut q = q0.clone();
        r.integrate(&q0, &rng.vec(r.nv(), 1.0), &mut q);
        State {
            q,
            v: rng.vec(r.nv(), 2.0),
            a: rng.vec(r.nv(), 5.0),
            f: rng.vec(12, 30.0),
        }
    }

    const N_CALLS: usize = 11;

    fn same_bits(a: &[f64], b: &[f64]) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
    }

    /// All outputs of robot call `call` at `s`, flattened.
    fn call(r: &RbdRobot, d: &mut RbdData, call: usize, s: &State) -> Vec<f64> {
        let (nv, mask) = (r.nv(), ContactMask::from_indices(&[0, 2, 3]));
        let mut kin = [ContactKinematics::default(); MAX_CONTACTS];
        let flat_kin = |kin: &[ContactKinematics]| -> Vec<f64> {
            kin.iter()
                .flat_map(|k| {
                    let mut x = k.position.to_vec();
                    x.extend(k.rotation.iter().flatten());
                    x.extend(k.velocity);
                    x.extend(k.acceleration);
                    x
                })
                .collect()
        };
        let flat_eq = |e: &EqLinearization| -> Vec<f64> {
            [
                &e.id, &e.c, &e.id_dq, &e.id_dv, &e.m, &e.jc, &e.jf, &e.c_dq, &e.c_dv,
            ]
            .iter()
            .flat_map(|x| x.iter().copied())
            .collect()
        };
        let f = &s.f[..9];
        match call {
            0 => {
                let mut tau = vec![0.0; nv];
                r.rnea(d, &s.q, &s.v, &s.a, mask, f, true, &mut tau);
                tau
            }
            1 => {
                r.contact_kinematics(d, &s.q, &s.v, &s.a, mask, &mut kin);
                flat_kin(&kin)
            }
            2 => {
                r.contact_placements(d, &s.q, mask, &mut kin);
                flat_kin(&kin)
            }
            3 => {
                let mut x = r.frame_position(d, &s.q, r.contact_frames[1]).to_vec();
                x.extend(r.com(d, &s.q));
                x
            }
            4 | 5 => {
                let mut e = EqLinearization::new(nv, 12);
                let p_ref = [[0.1, 0.2, -0.3]; MAX_CONTACTS];
                let world = call == 5;
                r.lifted_linearization(
                    d, &s.q, &s.v, &s.a, mask, f, 400.0, 40.0, &p_ref, world, &mut e,
                );
                flat_eq(&e)
            }
            6 => {
                let mut e = EqLinearization::new(nv, 12);
                r.impulse_linearization(d, &s.q, &s.v, &s.a, mask, f, false, &mut e);
                flat_eq(&e)
            }
            // The impact grid's residual calls: RNEA at v = 0 without gravity, the contact
            // velocities at v + δv (what `impulse_linearization` at (q, v, a) holds).
            9 => {
                let mut tau = vec![0.0; nv];
                r.rnea(d, &s.q, &vec![0.0; nv], &s.a, mask, f, false, &mut tau);
                tau
            }
            10 => {
                let vp: Vec<f64> = s.v.iter().zip(&s.a).map(|(x, y)| x + y).collect();
                r.contact_kinematics(d, &s.q, &vp, &vec![0.0; nv], mask, &mut kin);
                flat_kin(&kin)
            }
            7 => {
                let (mut lin, mut ang) = (vec![0.0; 9 * nv], vec![0.0; 9 * nv]);
                r.contact_jacobians(d, &s.q, mask, &mut lin, &mut ang, &mut kin);
                lin.extend(ang);
                lin.extend(flat_kin(&kin));
                lin
            }
            _ => {
                let mut j = vec![0.0; 3 * nv];
                let mut x = r
                    .frame_position_jacobian(d, &s.q, r.contact_frames[2], &mut j)
                    .to_vec();
                x.extend(&j);
                x.extend(r.com_jacobian(d, &s.q, &mut j));
                x.extend(&j);
                x
            }
        }
    }

    #[test]
    fn reused_data_equals_fresh_data_in_any_call_order() {
        let model = Model::from_urdf_file(URDF, RootJoint::FreeFlyer).unwrap();
        let r = RbdRobot::from_names(model, &FEET).unwrap();
        let mut rng = Lcg(5);
        let states: Vec<State> = (0..2).map(|_| state(&r, &mut rng)).collect();
        let fresh: Vec<Vec<Vec<f64>>> = states
            .iter()
            .map(|s| {
                (0..N_CALLS)
                    .map(|c| call(&r, &mut r.new_data(), c, s))
                    .collect()
            })
            .collect();
        let mut d = r.new_data();
        let (mut hits, mut misses) = (0, 0);
        let mut last = usize::MAX;
        for step in 0..400 {
            // Runs of calls at one configuration (hits), then a switch (a miss).
            let si = (step / 3 + (rng.uniform() > 0.6) as usize) % 2;
            let c = ((rng.uniform() + 1.0) * 0.5 * N_CALLS as f64) as usize % N_CALLS;
            if si == last {
                hits += 1;
            } else {
                misses += 1;
            }
            last = si;
            let got = call(&r, &mut d, c, &states[si]);
            assert!(
                same_bits(&got, &fresh[si][c]),
                "step {step}: call {c} at state {si} differs from fresh data"
            );
        }
        assert!(hits > 100 && misses > 50, "hits {hits}, misses {misses}");
    }

    /// After a linearization the residual calls at its arguments are memo hits; a one-bit
    /// change of v, a or a force is a miss (and gives the fresh values at the changed state).
    #[test]
    fn residual_calls_reuse_the_sweep_only_at_its_arguments() {
        let model = Model::from_urdf_file(URDF, RootJoint::FreeFlyer).unwrap();
        let r = RbdRobot::from_names(model, &FEET).unwrap();
        let mut rng = Lcg(13);
        let s = state(&r, &mut rng);
        let mut d = r.new_data();
        let mask = ContactMask::from_indices(&[0, 2, 3]);
        let zeros = vec![0.0; r.nv()];
        let vp: Vec<f64> = s.v.iter().zip(&s.a).map(|(x, y)| x + y).collect();
        call(&r, &mut d, 4, &s);
        let tau_parts = [&s.q[..], &s.v, &s.a, &s.f[..9]];
        assert!(d.memo.tau.holds(&tau_parts, SweepMemo::tau_tag(mask, true)));
        assert!(d.memo.kinematics.holds(&[&s.q, &s.v, &s.a], 0));
        call(&r, &mut d, 6, &s);
        let tau_parts = [&s.q[..], &zeros, &s.a, &s.f[..9]];
        assert!(
            d.memo
                .tau
                .holds(&tau_parts, SweepMemo::tau_tag(mask, false))
        );
        assert!(d.memo.kinematics.holds(&[&s.q, &vp, &zeros], 0));
        let flip = |x: &mut f64| *x = f64::from_bits(x.to_bits() ^ (1 << 20));
        for (what, linearization, residual_calls) in [
            ("v", 4, [0, 1]),
            ("a", 4, [0, 1]),
            ("f", 4, [0, 1]),
            ("v", 6, [9, 10]),
            ("a", 6, [9, 10]),
            ("f", 6, [9, 10]),
        ] {
            let mut s2 = State {
                q: s.q.clone(),
                v: s.v.clone(),
                a: s.a.clone(),
                f: s.f.clone(),
            };
            match what {
                "v" => flip(&mut s2.v[10]),
                "a" => flip(&mut s2.a[4]),
                _ => flip(&mut s2.f[7]),
            }
            for c in residual_calls {
                let want = call(&r, &mut r.new_data(), c, &s2);
                call(&r, &mut d, linearization, &s);
                let got = call(&r, &mut d, c, &s2);
                assert!(
                    same_bits(&got, &want),
                    "{what}: call {c} after {linearization}"
                );
            }
        }
    }

    /// A configuration that differs from the cached one in one low mantissa bit of one joint
    /// (relative change ~1e-10, the same v, a, f) is a miss.
    #[test]
    fn one_bit_change_of_q_recomputes_the_placements() {
        let model = Model::from_urdf_file(URDF, RootJoint::FreeFlyer).unwrap();
        let r = RbdRobot::from_names(model, &FEET).unwrap();
        let mut rng = Lcg(9);
        let s = state(&r, &mut rng);
        let mut s2 = state(&r, &mut rng);
        s2.q.clone_from(&s.q);
        s2.v.clone_from(&s.v);
        s2.a.clone_from(&s.a);
        s2.f.clone_from(&s.f);
        let k = r.nq() - 2; // RR thigh
        s2.q[k] = f64::from_bits(s.q[k].to_bits() ^ (1 << 20));
        let mut d = r.new_data();
        for c in 0..N_CALLS {
            let want = call(&r, &mut r.new_data(), c, &s2);
            // A stale hit would return the values at s: they differ.
            assert!(
                want != call(&r, &mut r.new_data(), c, &s),
                "call {c} ignores the change"
            );
            call(&r, &mut d, 0, &s);
            let got = call(&r, &mut d, c, &s2);
            assert!(same_bits(&got, &want), "call {c}");
        }
    }
}
