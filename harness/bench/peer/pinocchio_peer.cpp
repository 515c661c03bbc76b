// pinocchio_peer: the C++ Pinocchio peer of `ahc bench` (issue 5).
//
// Times, in one run and alternating, what a user of Pinocchio would call for the quantities our
// generated controllers compute, on the same pre-generated random states:
//   pinocchio-rnea                 tau = rnea(q, dq, ddqr)                (inverse dynamics, O(n))
//   pinocchio-regressor            Y = computeJointTorqueRegressor(q, dq, ddqr)   (n x 10n)
//   pinocchio-le-online            the Slotine-Li part of the le-online step, route of the brief:
//                                  see le_online() below
//   pinocchio-le-online-regressor  the same outputs from the Slotine-Li regressor alone
//                                  (tau = Y_SL theta^): the cheaper route, for a fair comparison
//
// Build (harness/peer_build.py does it): linked against the pin wheel's libpinocchio_default
// (-DAHC_PEER_LINKED, -O2, no -march=native: the wheel's Eigen alignment must match), or
// header-only (-O3 -march=native; Pinocchio's algorithms compiled with our flags). The URDF
// parser lives only in the shared library, so the header-only build reads a model that the
// linked build wrote with `save` (Pinocchio's saveToText; reloading gives an identical model).
//
// Usage:
//   pinocchio_peer info
//   pinocchio_peer save  URDF OUT.txt [joint=value ...]        (linked build only)
//   pinocchio_peer time  MODEL STATES REPEATS TARGET_MS [joint=value ...]
//   pinocchio_peer check MODEL STATES K [joint=value ...]
//   pinocchio_peer count MODEL STATES IMPL [joint=value ...]   (for callgrind: see cmd_count)
//   pinocchio_peer paired MODEL STATES PLUGIN OUR_STATES IMPL REPEATS TARGET_MS [joint=value ...]
//                                      our step (PLUGIN: harness/bench/driver.c built as a plugin,
//                                      on OUR_STATES) and IMPL, block by block: see cmd_paired
// MODEL is a .urdf (linked build; the listed joints are locked at the values) or a saved .txt.
// STATES is the binary file peer_build.write_states writes: int64 magic, N, nv, np, then float64
// arrays q, dq, dqr, ddqr (N x nv each, row-major; q holds joint angles, continuous joints as one
// angle) and theta^ (N x np, np = 10 nv, Pinocchio's dynamic-parameter order a link).
// Output: JSON on stdout (time: a list of records; check: the outputs for the first K states).

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <ctime>
#include <fstream>
#include <map>
#include <stdexcept>
#include <string>
#include <vector>

#include <Eigen/Core>
#include <dlfcn.h>

#include "pinocchio/multibody.hpp"
#include "pinocchio/algorithm/crba.hpp"
#include "pinocchio/algorithm/model.hpp"
#include "pinocchio/algorithm/regressor.hpp"
#include "pinocchio/algorithm/rnea.hpp"
#include "pinocchio/serialization.hpp"
#ifdef AHC_PEER_LINKED
#include "pinocchio/parsers/urdf.hpp"
#endif

#ifndef AHC_PEER_BUILD
#define AHC_PEER_BUILD "unknown"
#endif
#ifndef AHC_PEER_FLAGS
#define AHC_PEER_FLAGS "unknown"
#endif

using Model = pinocchio::Model;
using Data = pinocchio::Data;
using VecX = Eigen::VectorXd;
using MatX = Eigen::MatrixXd;
// Eigen::Ref arguments select the wheel's explicit instantiations (rnea, crba, Coriolis, gravity);
// a plain VectorXd would quietly instantiate a private copy with our flags.
using CRef = Eigen::Ref<const VecX>;

static const int64_t STATES_MAGIC = 0x50434841;  // "AHCP"

struct States {
  int64_t N = 0, nv = 0, np = 0;
  std::vector<VecX> q, dq, dqr, ddqr, theta;  // q: Pinocchio configuration (nq), after conversion
};

// ---- model and states ---------------------------------------------------------------------

static std::map<std::string, double> parse_locks(int argc, char ** argv, int first) {
  std::map<std::string, double> locks;
  for (int i = first; i < argc; ++i) {
    std::string s(argv[i]);
    size_t eq = s.find('=');
    if (eq == std::string::npos) throw std::runtime_error("expected joint=value, got " + s);
    locks[s.substr(0, eq)] = std::stod(s.substr(eq + 1));
  }
  return locks;
}

static bool ends_with(const std::string & s, const std::string & tail) {
  return s.size() >= tail.size() && s.compare(s.size() - tail.size(), tail.size(), tail) == 0;
}

// Write one joint angle into a configuration vector (continuous joints: cos, sin).
static void set_angle(const Model & model, size_t j, double angle, VecX & config) {
  const int iq = model.joints[j].idx_q(), nq = model.joints[j].nq(), nv = model.joints[j].nv();
  if (nq == 1 && nv == 1) {
    config[iq] = angle;
  } else if (nq == 2 && nv == 1) {
    config[iq] = std::cos(angle);
    config[iq + 1] = std::sin(angle);
  } else {
    throw std::runtime_error("joint " + model.names[j] + ": only single-axis joints are supported");
  }
}

static Model load_model(const std::string & path, const std::map<std::string, double> & locks) {
  Model model;
  if (ends_with(path, ".txt")) {
    if (!locks.empty()) throw std::runtime_error("a saved model has its joints locked already");
    model.loadFromText(path);
    return model;
  }
#ifdef AHC_PEER_LINKED
  Model full;
  pinocchio::urdf::buildModel(path, full);
  if (locks.empty()) return full;
  VecX q_ref = pinocchio::neutral(full);
  std::vector<pinocchio::JointIndex> ids;
  for (const auto & kv : locks) {
    if (!full.existJointName(kv.first)) throw std::runtime_error("no joint " + kv.first);
    pinocchio::JointIndex j = full.getJointId(kv.first);
    set_angle(full, j, kv.second, q_ref);
    ids.push_back(j);
  }
  std::sort(ids.begin(), ids.end());
  return pinocchio::buildReducedModel(full, ids, q_ref);
#else
  throw std::runtime_error("this header-only build reads saved .txt models only");
#endif
}

static States read_states(const std::string & path, const Model & model) {
  std::ifstream f(path, std::ios::binary);
  if (!f) throw std::runtime_error("cannot open " + path);
  int64_t head[4];
  f.read(reinterpret_cast<char *>(head), sizeof head);
  if (!f || head[0] != STATES_MAGIC) throw std::runtime_error(path + ": not a states file");
  States s;
  s.N = head[1], s.nv = head[2], s.np = head[3];
  if (s.nv != model.nv || s.np != 10 * (model.njoints - 1) || model.nv != model.njoints - 1)
    throw std::runtime_error(path + ": sizes do not match the model (nv " +
                             std::to_string(model.nv) + ")");
  auto block = [&](std::vector<VecX> & out, int64_t width) {
    out.assign(s.N, VecX(width));
    for (int64_t i = 0; i < s.N; ++i) f.read(reinterpret_cast<char *>(out[i].data()), 8 * width);
  };
  std::vector<VecX> angles;
  block(angles, s.nv);
  block(s.dq, s.nv);
  block(s.dqr, s.nv);
  block(s.ddqr, s.nv);
  block(s.theta, s.np);
  if (!f) throw std::runtime_error(path + ": truncated");
  s.q.assign(s.N, VecX(model.nq));
  for (int64_t i = 0; i < s.N; ++i)
    for (size_t j = 1; j < model.joints.size(); ++j)
      set_angle(model, j, angles[i][model.joints[j].idx_v()], s.q[i]);
  return s;
}

// ---- the implementations ------------------------------------------------------------------

struct Outputs {
  VecX tau, dtheta;      // torque (nv); adaptation product Y_SL^T e (np)
  MatX Y;                // the Slotine-Li regressor (nv x np)
};

// The nominal model (URDF inertias) serves rnea and the regressors; the le-online route writes
// the estimates theta^ into its own copy, `est`, as a user keeps an estimated model beside the
// nominal one.
struct Peer {
  Model model, est;
  Data data, data_est;
  explicit Peer(const Model & m) : model(m), est(m), data(m), data_est(m) {}
};

// rnea and the regressor leave their results in data.tau and data.jointTorqueRegressor.
static void rnea_step(Peer & p, const States & s, int64_t i) {
  pinocchio::rnea(p.model, p.data, CRef(s.q[i]), CRef(s.dq[i]), CRef(s.ddqr[i]));
}

static void regressor_step(Peer & p, const States & s, int64_t i) {
  pinocchio::computeJointTorqueRegressor(p.model, p.data, s.q[i], s.dq[i], s.ddqr[i]);
}

// The Slotine-Li regressor from two calls of Pinocchio's joint-torque regressor.
// Pinocchio's Y(q, v, a) theta = M(q) a + c(q, v) + g(q) with c(q, v) = C(q, v) v quadratic in v;
// the Christoffel C is symmetric in its two velocity slots, so by polarisation
// C(q, dq) dqr = [c(dq + dqr) - c(dq - dqr)] / 4, and with c(k v) = k^2 c(v):
//   Y_SL(q, dq, dqr, ddqr) = 2 Y(q, (dq + dqr) / (2 sqrt 2), ddqr / 2) - Y(q, (dq - dqr) / 2, 0)
// (the gravity columns enter 2 - 1 = 1 times). Exact up to rounding; o.Y holds the result.
struct LeWork {
  VecX v1, a1, v2, a2, e;  // a2 stays zero
};

static void slotine_li_regressor(Peer & p, const States & s, int64_t i, Outputs & o, LeWork & w) {
  w.v1 = (s.dq[i] + s.dqr[i]) * (0.5 * M_SQRT1_2);
  w.a1 = 0.5 * s.ddqr[i];
  w.v2 = 0.5 * (s.dq[i] - s.dqr[i]);
  o.Y = pinocchio::computeJointTorqueRegressor(p.model, p.data, s.q[i], w.v1, w.a1);
  pinocchio::computeJointTorqueRegressor(p.model, p.data, s.q[i], w.v2, w.a2);
  o.Y = 2.0 * o.Y - p.data.jointTorqueRegressor;
}

// The le-online route of the brief (what a user would write with Pinocchio), per step:
//  1. the estimates theta^ change every step, so they are written into the model's inertias
//     (Inertia::FromDynamicParameters, one link at a time);
//  2. at theta^: M = crba(q) (upper triangle, mirrored), C = computeCoriolisMatrix(q, dq) (the
//     Christoffel C, THEORY 2), G = computeGeneralizedGravity(q);
//     tau = M ddqr + C dqr + G        (= Y_SL(q, dq, dqr, ddqr) theta^, the model torque);
//  3. the adaptation product dtheta = Y_SL^T e with e = dq - dqr (the sliding variable in joint
//     space, X s) and Y_SL from two joint-torque regressor calls (slotine_li_regressor).
// Not included (the same for every route): the constraint quantities E, F, X, the force term
// kappa, the gains, and the integration of theta^; our generated le-online step does those too.
static void le_online_step(Peer & p, const States & s, int64_t i, Outputs & o, LeWork & w) {
  const VecX & th = s.theta[i];
  for (int j = 1; j < p.est.njoints; ++j)
    p.est.inertias[j] = pinocchio::Inertia::FromDynamicParameters(th.segment<10>(10 * (j - 1)));
  const CRef q(s.q[i]), dq(s.dq[i]);
  Data & d = p.data_est;
  pinocchio::crba(p.est, d, q);
  d.M.triangularView<Eigen::StrictlyLower>() =
      d.M.transpose().triangularView<Eigen::StrictlyLower>();
  pinocchio::computeCoriolisMatrix(p.est, d, q, dq);
  pinocchio::computeGeneralizedGravity(p.est, d, q);
  o.tau.noalias() = d.M * s.ddqr[i];
  o.tau.noalias() += d.C * s.dqr[i];
  o.tau += d.g;
  slotine_li_regressor(p, s, i, o, w);
  w.e = s.dq[i] - s.dqr[i];
  o.dtheta.noalias() = o.Y.transpose() * w.e;
}

static void le_online_regressor_step(Peer & p, const States & s, int64_t i, Outputs & o,
                                     LeWork & w) {
  slotine_li_regressor(p, s, i, o, w);
  o.tau.noalias() = o.Y * s.theta[i];
  w.e = s.dq[i] - s.dqr[i];
  o.dtheta.noalias() = o.Y.transpose() * w.e;
}

// ---- timing -------------------------------------------------------------------------------

static double now_ns() {
  timespec t;
  clock_gettime(CLOCK_MONOTONIC, &t);
  return 1e9 * double(t.tv_sec) + double(t.tv_nsec);
}

struct Impl {
  const char * name;
  int kind;  // 0 rnea, 1 regressor, 2 le-online, 3 le-online-regressor
};

static const Impl IMPLS[] = {{"pinocchio-rnea", 0},
                             {"pinocchio-regressor", 1},
                             {"pinocchio-le-online", 2},
                             {"pinocchio-le-online-regressor", 3}};
static const int N_IMPLS = 4;

// One element of the outputs that each call leaves behind; summed into a sink that is printed,
// so the compiler cannot drop the work (and it reads memory the call wrote).
static double touch(int kind, const Peer & p, const Outputs & o, int64_t i) {
  switch (kind) {
  case 0:
    return p.data.tau[i % p.data.tau.size()];
  case 1: {
    const MatX & Y = p.data.jointTorqueRegressor;
    return Y(i % Y.rows(), i % Y.cols());
  }
  default:
    return o.tau[i % o.tau.size()] + o.dtheta[i % o.dtheta.size()];
  }
}

static void call(int kind, Peer & p, const States & s, int64_t i, Outputs & o, LeWork & w) {
  switch (kind) {
  case 0:
    rnea_step(p, s, i);
    break;
  case 1:
    regressor_step(p, s, i);
    break;
  case 2:
    le_online_step(p, s, i, o, w);
    break;
  default:
    le_online_regressor_step(p, s, i, o, w);
  }
}

// Time `calls` calls cycled over the states; returns ns a call.
static double timed_block(int kind, Peer & p, const States & s, int64_t calls, Outputs & o,
                          LeWork & w, double & sink) {
  double acc = 0.0;
  const double t0 = now_ns();
  for (int64_t k = 0; k < calls; ++k) {
    const int64_t i = k % s.N;
    call(kind, p, s, i, o, w);
    acc += touch(kind, p, o, k);
  }
  const double t1 = now_ns();
  sink += acc;
  return (t1 - t0) / double(calls);
}

static void print_outputs_json(const char * key, const VecX & v, bool comma) {
  std::printf("\"%s\": [", key);
  for (Eigen::Index k = 0; k < v.size(); ++k) std::printf("%s%.17g", k ? ", " : "", v[k]);
  std::printf("]%s", comma ? ", " : "");
}

static void print_matrix_json(const char * key, const MatX & m, bool comma) {
  std::printf("\"%s\": [", key);
  for (Eigen::Index r = 0; r < m.rows(); ++r) {
    std::printf("%s[", r ? ", " : "");
    for (Eigen::Index c = 0; c < m.cols(); ++c) std::printf("%s%.17g", c ? ", " : "", m(r, c));
    std::printf("]");
  }
  std::printf("]%s", comma ? ", " : "");
}

static void init_outputs(const Model & model, Outputs & o, LeWork & w) {
  const int nv = model.nv, np = 10 * (model.njoints - 1);
  o.tau = VecX::Zero(nv);
  o.dtheta = VecX::Zero(np);
  o.Y = MatX::Zero(nv, np);
  w.v1 = w.a1 = w.v2 = w.a2 = w.e = VecX::Zero(nv);
}

static double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const size_t h = v.size() / 2;
  return v.size() % 2 ? v[h] : 0.5 * (v[h - 1] + v[h]);
}

static int cmd_time(const Model & model, const States & s, int repeats, double target_ms) {
  Peer p(model);
  Outputs o;
  LeWork w;
  init_outputs(model, o, w);
  double sink = 0.0;
  // Warm up each implementation, then size its block to about target_ms (from the fastest of
  // three probes: a probe slowed by another process must not shrink the block).
  const int64_t probe = std::max<int64_t>(s.N, 200);
  int64_t calls[N_IMPLS];
  for (int m = 0; m < N_IMPLS; ++m) {
    double ns = 1e300;
    for (int k = 0; k < 4; ++k) {
      const double t = timed_block(IMPLS[m].kind, p, s, probe, o, w, sink);
      if (k > 0) ns = std::min(ns, t);  // the first is the warm-up
    }
    calls[m] = std::max<int64_t>(int64_t(target_ms * 1e6 / std::max(ns, 1.0)), 100);
  }
  std::vector<std::vector<double>> ns(N_IMPLS);
  for (int r = 0; r < repeats; ++r)
    for (int k = 0; k < N_IMPLS; ++k) {
      const int m = (k + r) % N_IMPLS;  // rotate the order: drifts of a noisy machine spread out
      timed_block(IMPLS[m].kind, p, s, std::min<int64_t>(calls[m], 1000), o, w, sink);  // re-warm
      ns[m].push_back(timed_block(IMPLS[m].kind, p, s, calls[m], o, w, sink));
    }
  std::printf("[");
  for (int m = 0; m < N_IMPLS; ++m) {
    const auto mm = std::minmax_element(ns[m].begin(), ns[m].end());
    std::printf("%s\n {\"impl\": \"%s\", \"n\": %d, \"ns_per_call_median\": %.3f, "
                "\"ns_per_call_min\": %.3f, \"ns_per_call_max\": %.3f, \"repeats\": %d, "
                "\"calls_per_repeat\": %lld, \"states\": %lld, \"build\": \"%s\", "
                "\"flags\": \"%s\", \"checksum\": %.17g, \"blocks\": [",
                m ? "," : "", IMPLS[m].name, model.nv, median(ns[m]), *mm.first, *mm.second,
                repeats, (long long)calls[m], (long long)s.N, AHC_PEER_BUILD, AHC_PEER_FLAGS,
                sink);
    for (size_t k = 0; k < ns[m].size(); ++k) std::printf("%s%.3f", k ? ", " : "", ns[m][k]);
    std::printf("]}");
  }
  std::printf("\n]\n");
  return 0;
}

// Every state through one implementation twice; the second pass runs inside ahc_count_pass,
// which is never inlined, so `valgrind --tool=callgrind --toggle-collect=ahc_count_pass` counts
// exactly N calls (the first pass takes the one-time costs: allocation, caches).
extern "C" __attribute__((noinline)) double ahc_count_pass(int kind, Peer & p, const States & s,
                                                          Outputs & o, LeWork & w) {
  double acc = 0.0;
  for (int64_t i = 0; i < s.N; ++i) {
    call(kind, p, s, i, o, w);
    acc += touch(kind, p, o, i);
  }
  return acc;
}

static int kind_of(const std::string & impl) {
  for (int m = 0; m < N_IMPLS; ++m)
    if (impl == IMPLS[m].name) return IMPLS[m].kind;
  throw std::runtime_error("unknown implementation " + impl);
}

static int cmd_count(const Model & model, const States & s, const std::string & impl) {
  const int kind = kind_of(impl);
  Peer p(model);
  Outputs o;
  LeWork w;
  init_outputs(model, o, w);
  double sink = 0.0;
  for (int64_t i = 0; i < s.N; ++i) call(kind, p, s, i, o, w);
  sink += ahc_count_pass(kind, p, s, o, w);
  std::printf("{\"impl\": \"%s\", \"calls\": %lld, \"checksum\": %.17g}\n", impl.c_str(),
              (long long)s.N, sink);
  return 0;
}

// Our step, from the plugin (driver.c compiled with -DAHC_PLUGIN: see its header), and IMPL
// alternating block by block in this one process, the order of each pair swapped every pair: on
// a shared machine whose speed changes from second to second, each pair of blocks runs in the
// same conditions, which blocks of two processes run at different times do not. Both warm up,
// and each block is sized to about target_ms from the fastest of three probes (as cmd_time).
static int cmd_paired(const Model & model, const States & s, const char * plugin,
                      const char * our_states, const std::string & impl, int repeats,
                      double target_ms) {
  const int kind = kind_of(impl);
  void * lib = dlopen(plugin, RTLD_NOW | RTLD_LOCAL);
  if (lib == nullptr) throw std::runtime_error(dlerror());
  auto open = reinterpret_cast<int (*)(const char *)>(dlsym(lib, "ahc_plugin_open"));
  auto ours = reinterpret_cast<double (*)(long)>(dlsym(lib, "ahc_plugin_block"));
  auto nonzero = reinterpret_cast<long (*)()>(dlsym(lib, "ahc_plugin_nonzero"));
  auto checksum = reinterpret_cast<double (*)()>(dlsym(lib, "ahc_plugin_checksum"));
  if (open == nullptr || ours == nullptr || nonzero == nullptr || checksum == nullptr)
    throw std::runtime_error(std::string(plugin) + ": not a timing plugin");
  open(our_states);
  Peer p(model);
  Outputs o;
  LeWork w;
  init_outputs(model, o, w);
  double sink = 0.0, ns_ours = 1e300, ns_peer = 1e300;
  const int64_t probe = std::max<int64_t>(s.N, 2000);
  for (int k = 0; k < 4; ++k) {
    const double a = ours(long(probe)), b = timed_block(kind, p, s, probe, o, w, sink);
    if (k > 0) {  // the first is the warm-up
      ns_ours = std::min(ns_ours, a);
      ns_peer = std::min(ns_peer, b);
    }
  }
  const long calls_ours = std::max<long>(long(target_ms * 1e6 / std::max(ns_ours, 1.0)), 100);
  const int64_t calls_peer = std::max<int64_t>(int64_t(target_ms * 1e6 / std::max(ns_peer, 1.0)),
                                               100);
  std::vector<double> a, b;
  for (int r = 0; r < repeats; ++r) {
    if (r % 2) b.push_back(timed_block(kind, p, s, calls_peer, o, w, sink));
    a.push_back(ours(calls_ours));
    if (r % 2 == 0) b.push_back(timed_block(kind, p, s, calls_peer, o, w, sink));
  }
  std::printf("{\"impl\": \"%s\", \"n\": %d, \"repeats\": %d, \"calls_ours\": %ld, "
              "\"calls_peer\": %lld, \"nonzero\": %ld, \"checksum\": %.17g, \"ours\": [",
              impl.c_str(), model.nv, repeats, calls_ours, (long long)calls_peer, nonzero(),
              sink + checksum());
  for (size_t k = 0; k < a.size(); ++k) std::printf("%s%.3f", k ? ", " : "", a[k]);
  std::printf("], \"peer\": [");
  for (size_t k = 0; k < b.size(); ++k) std::printf("%s%.3f", k ? ", " : "", b[k]);
  std::printf("]}\n");
  return 0;
}

static int cmd_check(const Model & model, const States & s, int64_t K) {
  Peer p(model);
  Outputs o;
  LeWork w;
  init_outputs(model, o, w);
  std::printf("[");
  for (int64_t i = 0; i < std::min(K, s.N); ++i) {
    std::printf("%s\n {", i ? "," : "");
    rnea_step(p, s, i);
    print_outputs_json("rnea", p.data.tau, true);
    regressor_step(p, s, i);
    print_matrix_json("regressor", p.data.jointTorqueRegressor, true);
    le_online_step(p, s, i, o, w);
    print_outputs_json("le_tau", o.tau, true);
    print_outputs_json("le_dtheta", o.dtheta, true);
    print_matrix_json("slotine_li", o.Y, true);
    le_online_regressor_step(p, s, i, o, w);
    print_outputs_json("ler_tau", o.tau, true);
    print_outputs_json("ler_dtheta", o.dtheta, false);
    std::printf("}");
  }
  std::printf("\n]\n");
  return 0;
}

int main(int argc, char ** argv) {
  try {
    const std::string cmd = argc > 1 ? argv[1] : "";
    if (cmd == "info") {
      std::printf("{\"build\": \"%s\", \"flags\": \"%s\", \"eigen\": \"%d.%d.%d\"}\n",
                  AHC_PEER_BUILD, AHC_PEER_FLAGS, EIGEN_WORLD_VERSION, EIGEN_MAJOR_VERSION,
                  EIGEN_MINOR_VERSION);
      return 0;
    }
    if (cmd == "save" && argc >= 4) {
      Model model = load_model(argv[2], parse_locks(argc, argv, 4));
      model.saveToText(argv[3]);
      return 0;
    }
    if (cmd == "time" && argc >= 6) {
      Model model = load_model(argv[2], parse_locks(argc, argv, 6));
      const States s = read_states(argv[3], model);
      return cmd_time(model, s, std::atoi(argv[4]), std::atof(argv[5]));
    }
    if (cmd == "check" && argc >= 5) {
      Model model = load_model(argv[2], parse_locks(argc, argv, 5));
      const States s = read_states(argv[3], model);
      return cmd_check(model, s, std::atoll(argv[4]));
    }
    if (cmd == "count" && argc >= 5) {
      Model model = load_model(argv[2], parse_locks(argc, argv, 5));
      const States s = read_states(argv[3], model);
      return cmd_count(model, s, argv[4]);
    }
    if (cmd == "paired" && argc >= 9) {
      Model model = load_model(argv[2], parse_locks(argc, argv, 9));
      const States s = read_states(argv[3], model);
      return cmd_paired(model, s, argv[4], argv[5], argv[6], std::atoi(argv[7]),
                        std::atof(argv[8]));
    }
    std::fprintf(stderr, "usage: %s info | save URDF OUT.txt [joint=value ...] | "
                 "time MODEL STATES REPEATS TARGET_MS [joint=value ...] | "
                 "check MODEL STATES K [joint=value ...] | "
                 "count MODEL STATES IMPL [joint=value ...] | "
                 "paired MODEL STATES PLUGIN OUR_STATES IMPL REPEATS TARGET_MS "
                 "[joint=value ...]\n", argv[0]);
    return 2;
  } catch (const std::exception & e) {
    std::fprintf(stderr, "pinocchio_peer: %s\n", e.what());
    return 1;
  }
}
