// JSON of a calibration: the keys of `astrocal solve --json`, which the service's REST answers reuse.
// Units are in the key names (SPEC §1); angles of β in degrees, σ in arcseconds, covariances in rad².
#pragma once

#include <nlohmann/json.hpp>

#include "astrocal/core/calibration.h"

namespace astrocal::format {

// [x, y, z] and [[row], [row], [row]].
nlohmann::ordered_json JsonVector(const Vector3d& v);
nlohmann::ordered_json JsonMatrix(const Matrix3d& m);

nlohmann::ordered_json ConditionToJson(const ConditionReport& condition);
nlohmann::ordered_json IncrementsToJson(std::span<const Increment> used,
                                        std::span<const RejectedIncrement> rejected,
                                        std::span<const DroppedEpoch> dropped);
// The figures of one estimate: estimator, beta_deg, sigma_beta_arcsec, sigma_beta_total_arcsec, P_beta_rad2,
// P_beta_total_rad2, termination, iterations (the "paper" object of a calibration).
nlohmann::ordered_json EstimateToJson(const BetaEstimate& estimate);
// SPEC §15: consistent, level, tests [{group, chi2, dof, p_value, scale, scale_upper, failed,
// applied_scale}], advice, widened, sigma_beta_total_declared_arcsec, P_beta_total_declared_rad2.
nlohmann::ordered_json ModelCheckToJson(const ModelCheck& check);
// SPEC §17: {"sigma_total_arcsec": [ψ, ϑ, γ] (null: no limit), "allow_widened"}.
nlohmann::ordered_json AcceptanceToJson(const AcceptanceLimits& limits);
// Every key of `astrocal solve --json` but summary.time_s; model_check when the estimator made one (batch).
nlohmann::ordered_json CalibrationToJson(const Calibration& calibration);
// SPEC §11's artefacts: per epoch C_vf_gcrs, P_avu_rad2, P_mfa_rad2; per increment A_imu, E_imu_rad2, A_avu,
// P_eps_avu_rad2, φ, axes, the final residual f and the outlier flag.
nlohmann::ordered_json CalibrationArtefactsToJson(const Calibration& calibration);

}  // namespace astrocal::format
