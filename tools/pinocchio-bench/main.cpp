// Times Pinocchio (from the `pin` wheel) on random A1 states, median per call.
// Usage: pinocchio-bench <a1.urdf> <n_states> <states_out.bin>
// Writes the states it used so that the kairos side (tools/pinocchio-bench/rust) times the
// same ones. Output lines: "<algorithm> <median_ns> <p10_ns> <p90_ns>".
#include <pinocchio/algorithm/aba-derivatives.hpp>
#include <pinocchio/algorithm/aba.hpp>
#include <pinocchio/algorithm/crba.hpp>
#include <pinocchio/algorithm/frames.hpp>
#include <pinocchio/algorithm/jacobian.hpp>
#include <pinocchio/algorithm/joint-configuration.hpp>
#include <pinocchio/algorithm/kinematics.hpp>
#include <pinocchio/algorithm/rnea-derivatives.hpp>
#include <pinocchio/algorithm/rnea.hpp>
#include <pinocchio/parsers/urdf.hpp>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <fstream>
#include <functional>
#include <random>
#include <string>
#include <vector>

using namespace pinocchio;
using Clock = std::chrono::steady_clock;

struct Stats {
  double median, p10, p90;
};

static Stats stats(std::vector<double> &t) {
  std::sort(t.begin(), t.end());
  auto at = [&](double f) { return t[static_cast<size_t>(f * (t.size() - 1))]; };
  return {at(0.5), at(0.1), at(0.9)};
}

// One timed call per state, after one untimed warm-up pass over all states.
static Stats time_per_state(size_t n, const std::function<void(size_t)> &f) {
  for (size_t i = 0; i < n; ++i) f(i);
  std::vector<double> t(n);
  for (size_t i = 0; i < n; ++i) {
    auto t0 = Clock::now();
    f(i);
    auto t1 = Clock::now();
    t[i] = std::chrono::duration<double, std::nano>(t1 - t0).count();
  }
  return stats(t);
}

int main(int argc, char **argv) {
  if (argc != 4) {
    std::fprintf(stderr, "usage: %s <urdf> <n_states> <states_out.bin>\n", argv[0]);
    return 2;
  }
  Model model;
  pinocchio::urdf::buildModel(argv[1], JointModelFreeFlyer(), model);
  Data data(model);
  const size_t n = std::stoul(argv[2]);

  // Random states: q within limits (free-flyer position in [-1, 1]), v, a, tau uniform.
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> u(-1.0, 1.0);
  Eigen::VectorXd lo = model.lowerPositionLimit, hi = model.upperPositionLimit;
  lo.head<3>().setConstant(-1.0);
  hi.head<3>().setConstant(1.0);
  std::vector<Eigen::VectorXd> qs(n), vs(n), as(n), taus(n);
  for (size_t i = 0; i < n; ++i) {
    Eigen::VectorXd q(model.nq);
    for (int k = 0; k < model.nq; ++k) q[k] = lo[k] + (hi[k] - lo[k]) * 0.5 * (u(rng) + 1.0);
    Eigen::Vector4d quat(u(rng), u(rng), u(rng), u(rng));
    q.segment<4>(3) = quat.normalized();
    qs[i] = q;
    vs[i] = Eigen::VectorXd::NullaryExpr(model.nv, [&]() { return 2.0 * u(rng); });
    as[i] = Eigen::VectorXd::NullaryExpr(model.nv, [&]() { return 5.0 * u(rng); });
    taus[i] = Eigen::VectorXd::NullaryExpr(model.nv, [&]() { return 20.0 * u(rng); });
  }

  // States file: u64 n, u64 nq, u64 nv, u64 njoints-1, then joint names (u64 len + bytes,
  // in Pinocchio order, free flyer first), then per state q, v, a, tau as f64.
  {
    std::ofstream out(argv[3], std::ios::binary);
    auto put_u64 = [&](uint64_t x) { out.write(reinterpret_cast<const char *>(&x), 8); };
    put_u64(n);
    put_u64(model.nq);
    put_u64(model.nv);
    put_u64(model.njoints - 1);
    for (int j = 1; j < model.njoints; ++j) {
      put_u64(model.names[j].size());
      out.write(model.names[j].data(), model.names[j].size());
    }
    for (size_t i = 0; i < n; ++i)
      for (auto *x : {&qs[i], &vs[i], &as[i], &taus[i]})
        out.write(reinterpret_cast<const char *>(x->data()), sizeof(double) * x->size());
  }

  Eigen::MatrixXd dq(model.nv, model.nv), dv(model.nv, model.nv), da(model.nv, model.nv);
  dq.setZero();
  dv.setZero();
  da.setZero();
  const char *feet[] = {"FL_foot", "FR_foot", "RL_foot", "RR_foot"};
  std::vector<FrameIndex> fids;
  for (auto f : feet) fids.push_back(model.getFrameId(f));
  Data::Matrix6x J(6, model.nv);
  J.setZero();

  struct Row {
    const char *name;
    std::function<void(size_t)> f;
  };
  std::vector<Row> rows = {
      {"rnea", [&](size_t i) { rnea(model, data, qs[i], vs[i], as[i]); }},
      {"aba", [&](size_t i) { aba(model, data, qs[i], vs[i], taus[i], Convention::WORLD); }},
      {"crba", [&](size_t i) { crba(model, data, qs[i], Convention::WORLD); }},
      {"nle", [&](size_t i) { nonLinearEffects(model, data, qs[i], vs[i]); }},
      {"rnea_derivatives",
       [&](size_t i) { computeRNEADerivatives(model, data, qs[i], vs[i], as[i], dq, dv, da); }},
      {"aba_derivatives",
       [&](size_t i) { computeABADerivatives(model, data, qs[i], vs[i], taus[i], dq, dv, da); }},
      {"forward_kinematics", [&](size_t i) { forwardKinematics(model, data, qs[i]); }},
      {"forward_kinematics_pva",
       [&](size_t i) { forwardKinematics(model, data, qs[i], vs[i], as[i]); }},
      {"fk_4_foot_jacobians",
       [&](size_t i) {
         computeJointJacobians(model, data, qs[i]);
         for (auto fid : fids) {
           getFrameJacobian(model, data, fid, LOCAL_WORLD_ALIGNED, J);
         }
       }},
  };
  // Clock overhead: an empty timed region.
  {
    volatile double sink = 0;
    auto s = time_per_state(n, [&](size_t i) { sink = sink + 1.0; });
    std::printf("clock_overhead %.1f %.1f %.1f\n", s.median, s.p10, s.p90);
  }
  for (auto &r : rows) {
    auto s = time_per_state(n, r.f);
    std::printf("%s %.1f %.1f %.1f\n", r.name, s.median, s.p10, s.p90);
  }
  std::printf("pinocchio_version %s\n", PINOCCHIO_VERSION);
  return 0;
}
