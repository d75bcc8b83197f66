#include "acceptance_options.h"

#include "astrocal/core/so3.h"

namespace astrocal::cli {

void AddAcceptanceOptions(CLI::App* cmd, AcceptanceArgs* args) {
  cmd->add_option("--acceptance-sigma-total-arcsec", args->sigma_total_arcsec,
                  "SPEC §17: the largest σ total accepted, one number or three (ψ ϑ γ), as the server's "
                  "acceptance.sigma_total_arcsec (0: no limit); above it the verdict is OUTSIDE_LIMITS")
      ->expected(1, 3)
      ->check(CLI::Range(0.0, 1e6));
  cmd->add_flag(
      "--acceptance-refuse-widened", args->refuse_widened,
      "SPEC §17: a σ widened by the model check is OUTSIDE_LIMITS (acceptance.allow_widened false)");
}

Result<AcceptanceLimits> AcceptanceOf(const AcceptanceArgs& args) {
  AcceptanceLimits limits;
  const std::vector<double>& v = args.sigma_total_arcsec;
  if (v.size() == 2)
    return InvalidArgument(
        "--acceptance-sigma-total-arcsec takes one number (every angle) or three (ψ ϑ γ), not two");
  if (v.size() == 1) limits.sigma_total_rad = Vector3d::Constant(v[0]) * so3::kArcsecToRad;
  if (v.size() == 3) limits.sigma_total_rad = Vector3d(v[0], v[1], v[2]) * so3::kArcsecToRad;
  limits.allow_widened = !args.refuse_widened;
  return limits;
}

}  // namespace astrocal::cli
