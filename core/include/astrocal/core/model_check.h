// SPEC §15 [beyond]: is the header's error model right? After the batch solve (§7.4), the co-estimated
// systematics are compared with their priors, group by group, and the whitened residuals with their
// expected χ²; a group that fails is widened by the variance scale the data support, and the solve repeated.
//
// A prior group g (x_g ~ N(0, P_g) declared; the solve gives x̂_g and its posterior block P̂_g): in the
// coordinates z = L⁻¹x, P_g = L Lᵀ, the posterior is M = L⁻¹ P̂_g L⁻ᵀ = U diag(r) Uᵀ, r_i ∈ [0, 1] the
// fraction of the prior left in direction i. Under the model w = Uᵀ L⁻¹ x̂ has Cov(w_i) = 1 − r_i, so
//   T = Σ_i w_i² / (1 − r_i) ~ χ²(k)
// over the k directions the data see (1 − r_i ≥ min_information_fraction; the skew misalignment, r = 1, is
// not among them). If the truth is x_g ~ N(0, s·P_g), w_i²/(1 − r_i) has mean c_i(s) = s(1 − r_i) + r_i:
// the variance scale ŝ = (T − Σ r_i) / Σ(1 − r_i) (a variance-component estimate), and its upper bound the s
// at which P(Σ c_i(s) χ²₁ ≤ T) = 1 − confidence (Satterthwaite: g·χ²(h) with the same first two moments).
// A residual group (the whitened star rows, the whitened gyro rows): T = Σ r², ν = rows − tr(H) (H the hat
// matrix of the linearised solve, so ν counts what the fit used), T ~ χ²(ν), ŝ = T/ν, upper bound
// T / χ²_ν(1 − confidence).
// p-values are one-sided (a model whose errors are larger than declared is the danger); the session is
// consistent when no test falls below level / (number of tests) (Bonferroni: at most `level` of the sessions
// of a right model are flagged; with ImuTypeEvidence, level + type_level).
// Units of one IMU type share its datasheet: the gyro prior groups' statistics of earlier sessions of the
// same type (ImuTypeEvidence: T, k, Σr, Σr² add up over independent units) are pooled with this session's,
// one more test per group, and a failed pooled group is widened by its pooled scale (SPEC §15 "Units of one
// type").
#pragma once

#include <Eigen/Dense>
#include <optional>
#include <string>
#include <vector>

#include "astrocal/core/session_data.h"

namespace astrocal {

// Names of the groups (the `group` of the JSON; a contract).
inline constexpr const char* kGroupGyroMisalignment = "gyro_misalignment";  // φ_ij, 6 (σ_φG)
inline constexpr const char* kGroupGyroScaleFactor = "gyro_scale_factor";   // k_i, 3 (σ_kG)
inline constexpr const char* kGroupGyroBias = "gyro_bias";                  // b_i, 3 (σ_bG)
inline constexpr const char* kGroupStarResiduals = "star_residuals";        // whitened star rows (σ_j)
inline constexpr const char* kGroupGyroResiduals = "gyro_residuals";        // whitened gyro rows (σ_wG)
// One camera's stage-one errors δα_i (P_αᵢ): "camera_<id>".
std::string CameraGroupName(int camera_id);

struct ModelCheckTest {
  std::string group;
  double chi2 = 0.0;
  double dof = 0.0;            // k directions seen (prior groups), or the residuals' effective ν
  double p_value = 1.0;        // P(χ²(dof) ≥ chi2)
  double scale = 1.0;          // ŝ: the variance the data support over the declared one (≥ 0)
  double scale_upper = 1.0;    // its upper confidence bound (ModelCheckOptions::confidence)
  bool failed = false;         // p_value < level / tests
  double applied_scale = 1.0;  // the variance factor of the repeated solve: scale_upper if failed, else 1
  // Prior groups: Σ r_i and Σ r_i² over the k directions seen; with chi2 and dof what pooling needs.
  double sum_r = 0.0, sum_r2 = 0.0;
};

// The gyro prior groups of earlier sessions of one IMU type (one session per unit), under their header's
// model: chi2, dof, sum_r and sum_r2 summed per group (the other fields unused).
struct ImuTypeEvidence {
  std::string imu_type;  // ImuTypeKey of their headers
  int sessions = 0;
  std::vector<ModelCheckTest> groups;
  // Adds one session's tests (its gyro prior groups; the others are not the IMU's datasheet).
  void Add(const std::vector<ModelCheckTest>& tests);
};

// The IMU type of a header: its declared gyro error model (σ_φG, σ_kG, σ_bG, σ_wG and T_IMU, 6 digits), so
// that units declared alike are pooled (e.g. "imu sigma_misalignment_rad=1.45444e-05 …").
std::string ImuTypeKey(const ImuSpec& imu);
// The key a session's evidence is pooled under (SPEC §15 "Units of one type"): its unit type when the header
// names one ("unit_type SNS-4 rev B"), else the declared gyro model (ImuTypeKey of its IMU).
std::string ImuTypeKey(const DeviceDescription& device);
// gyro_misalignment, gyro_scale_factor, gyro_bias: the groups pooled over an IMU type.
bool IsImuTypeGroup(const std::string& group);

struct ModelCheckOptions {
  bool enabled = true;       // run the check after the batch solve
  bool widen = true;         // widen the failed groups and solve again (else only report)
  double level = 0.01;       // of the whole session's check (each test at level / tests)
  double confidence = 0.90;  // one-sided confidence of the upper bound a failed group is widened by
  double min_information_fraction = 0.05;  // a direction counts when the data took ≥ this of its prior
  // Earlier sessions of this unit's IMU type (none: the session is checked alone). The pooled tests are at
  // type_level together (their own Bonferroni share; the session's tests keep `level`), and a failed one is
  // widened by its bound at type_confidence (0.5: about the pooled estimate, which tens of directions make
  // tight; SPEC §15 "Units of one type").
  std::optional<ImuTypeEvidence> imu_type_evidence;
  double type_level = 0.001;
  double type_confidence = 0.5;
};

struct ModelCheck {
  bool consistent = true;
  double level = 0.01;
  std::vector<ModelCheckTest> tests;
  std::string advice;    // in words, naming the header's σ of each failed group
  bool widened = false;  // the failed groups were widened and β, P_β solved again with them
  // The estimate under the header's model (the first solve), kept beside the widened one.
  Matrix3d declared_C_vf_to_mf = Matrix3d::Identity();
  Matrix3d declared_P_beta_total_rad2 = Matrix3d::Zero();
  // With ImuTypeEvidence: the type, the earlier sessions pooled and this session's gyro prior groups pooled
  // with theirs (group names as in tests; `failed` counts toward consistent; a failed one's applied_scale
  // is what its group is widened by, over the session's own).
  std::string imu_type;
  int type_sessions = 0;
  std::vector<ModelCheckTest> type_tests;
};

// What the check needs from a solve, in the model's own terms (the batch fills it; tests build it by hand).
struct ModelCheckInput {
  struct PriorGroup {
    std::string group;
    Eigen::VectorXd estimate;   // x̂_g
    Eigen::MatrixXd prior;      // P_g, the declared covariance
    Eigen::MatrixXd posterior;  // P̂_g, the block of the solve's covariance (all other states marginalised)
  };
  struct ResidualGroup {
    std::string group;
    double chi2 = 0.0;  // Σ r² of the group's whitened rows
    double dof = 0.0;   // rows − tr(H) over them
  };
  std::vector<PriorGroup> priors;
  std::vector<ResidualGroup> residuals;
};

// The tests of one prior group and one residual group (level: of this one test).
ModelCheckTest TestPriorGroup(const ModelCheckInput::PriorGroup& group, const ModelCheckOptions& options,
                              double level);
ModelCheckTest TestResidualGroup(const ModelCheckInput::ResidualGroup& group,
                                 const ModelCheckOptions& options, double level);
// Every test at level / count; consistent, the scales applied, and the advice in words for this device.
ModelCheck RunModelCheck(const ModelCheckInput& input, const ModelCheckOptions& options,
                         const DeviceDescription& device);
// consistent, applied_scale and advice again from the tests' `failed` (after tests were replaced).
void FinalizeModelCheck(ModelCheck& check, const ModelCheckOptions& options, const DeviceDescription& device);
// star_residuals and gyro_residuals (the noise groups; the others are priors of the systematics).
bool IsResidualGroup(const std::string& group);

// The header's error model widened by a check's applied scales: σ_φG, σ_kG, σ_bG, σ_wG by √s, P_αᵢ by s.
// (The star and gyro residual groups also scale the epochs' and increments' noise: estimator_batch.cpp.)
DeviceDescription WidenedDevice(const DeviceDescription& device, const ModelCheck& check);
// The applied variance scale of a group, 1 when it has none or passed (its type test's when that failed).
double AppliedScale(const ModelCheck& check, const std::string& group);

// The χ² distribution: P(χ²(k) ≤ x) (the regularised lower incomplete gamma P(k/2, x/2)), its upper tail,
// and the p-quantile (bisection on the CDF, to 1e-10 relative).
double ChiSquareCdf(double k, double x);
double ChiSquareSurvival(double k, double x);
double ChiSquareQuantileExact(double k, double p);
// Fisher's F distribution with d1 and d2 degrees of freedom: P(F ≥ x) (the regularised incomplete beta
// I_{d2/(d2 + d1 x)}(d2/2, d1/2), by its continued fraction).
double FisherSurvival(double d1, double d2, double x);

}  // namespace astrocal
