#!/usr/bin/env bash
# Writes docs/ACCURACY.md: every estimator on the same 200 simulated sessions in three scenarios (issue 6).
# Usage: deploy/accuracy.sh [runs]   (default 200; about five minutes on 2 cores)
# ASTROCAL_CLI=path/to/astrocal picks another build of the command line (default build/release).
set -euo pipefail
cd "$(dirname "$0")/.."
runs="${1:-200}"
cli="${ASTROCAL_CLI:-build/release/client/astrocal}"
if [[ ! -x "$cli" ]]; then deploy/build.sh release; fi
out=docs/ACCURACY.md
machine="$(nproc) × $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ *//'), $(free -g | awk '/Mem:/ {print $2}') GiB, $(. /etc/os-release && echo "$PRETTY_NAME")"
commit="$(git rev-parse --short HEAD 2>/dev/null || echo unknown)"

# The sections measured by hand (4b–4d: the tests' and `astrocal line`'s lines; 5: the adaptive station's runs),
# kept from the file as it is, from the line that starts with $1 up to the one that starts with $2 (or the end).
keep() {
  [[ -f "$out" ]] || return 0
  awk -v from="$1" -v to="$2" 'index($0, from) == 1 { on = 1 } to != "" && index($0, to) == 1 { on = 0 } on' "$out"
}

scenario() {  # title, description, montecarlo arguments…
  local title="$1" description="$2"
  shift 2
  echo "## $title"
  echo
  echo "$description"
  echo
  echo "\`astrocal montecarlo --runs $runs $*\`"
  echo
  "$cli" montecarlo --runs "$runs" "$@" --markdown 2>/dev/null
  echo
}

{
  cat <<HEAD
# Accuracy of the estimators (Monte Carlo)

Made by \`deploy/accuracy.sh $runs\` at commit $commit on $machine. Every estimator runs on the same
$runs seeded sessions of each scenario (seeds 1…$runs, or 1001… for the hard one); the truth is the
simulator's. Columns: RMS of the error per Euler angle (the error taken as a rotation, so Euler ambiguities
do not count); the mean σ of the estimator's total covariance P_β,total (SPEC §13) and of its own P_β (the
paper's: residual-based, §7.3; weighted: (HᵀWH)⁻¹; batch: the Ceres covariance with the systematics in its
state, so both are the same); the mean NEES δβᵀP⁻¹δβ with each, which an honest covariance keeps inside
the χ² 95 % band given under each table; the fraction of runs inside ±3σ_total per angle; and the RMS error
over the Cramér–Rao bound of the session (the joint linearised model at the truth, with the 12 gyro constants
and the cameras' stage-one errors unknown with their priors; computed per session, averaged as variances).

The estimators (SPEC §7.2–§7.4, core/include/astrocal/core/estimators.h): \`paper\` is the paper's
Gauss–Newton from β₀ = 0 with equal weights; \`weighted\` minimises Σ fᵀWf with W = (C P_εavu Cᵀ + E_imu)⁻¹
on the rotation manifold from the hand-eye start; \`robust\` adds a Cauchy loss and leaves out the increments
beyond χ²₃(0.999); \`batch\` is the factor graph over every epoch with the gyro constants and the cameras'
stage-one errors co-estimated, the star attitudes per camera, and faulty epochs left out. The default of the
CLI and the service is \`batch\`.

HEAD
  scenario "1. The paper's scenario, every error on" \
    "73 epochs, 12 turns, three axis bundles (≈ 36 min); star noise 2″, cameras' stage-one errors 1.5″, the paper's IMU with white noise, bias, scale and misalignment (SPEC §3, §10)." \
    --scenario paper --seed 1
  scenario "2. The same scenario, white noise only" \
    "As 1, with no gyro bias, scale or misalignment and exact camera angles (the header says so); star noise and the gyro's white noise remain." \
    --scenario paper --seed 1 --no-gyro-bias --no-gyro-scale-misalignment --no-camera-errors
  scenario "3. Hard: large β, fewer and noisier stars, time-sync faults" \
    "As 1 with β = (140, −50, 100)°, stars to V = 6.2 only, σ = 4″ per bright star, and 3 epochs per session whose stars are all turned by 40″ (a time-sync fault, the paper's Fig. 2 outliers)." \
    --scenario paper --seed 1001 --beta-deg 140 -50 100 --magnitude-limit 6.2 --sigma-star-arcsec 4 --outlier-epochs 3 --outlier-arcsec 40
  cat <<MC
## 4. The model check (SPEC §15): when the header's σ is wrong

The paper's scenario as in 1, seeds 1…$runs, \`batch\` only; the simulated unit's errors of one group are K× the
σ its header declares (\`--error-scale GROUP=K\`), every other error as declared. Columns: the runs whose
check failed (7 tests together at 1 %, Bonferroni), the fraction of runs in which each group failed, the mean
NEES with P_β,total of the header's model (the first solve) and after the widening (✗: outside the χ² 95 %
band of the mean over $runs runs), the latter over the flagged and the other runs apart, the RMS error and the
mean σ_total after the widening. Failed groups are widened by the one-sided 90 % upper bound of their variance
scale.

\`astrocal montecarlo --runs $runs --scenario paper --seed 1 --estimator batch [--error-scale GROUP=K] --model-check-row\`

| true errors | runs | flagged | groups failed (fraction of runs) | NEES, header's model | NEES, widened | NEES flagged / other runs | RMS error ψ / ϑ / γ (″) | mean σ_total (″) |
|---|---|---|---|---|---|---|---|---|
MC
  for e in "" gyro_misalignment=3 gyro_misalignment=10 gyro_scale_factor=10 gyro_bias=5 camera_alpha=5 \
    camera_alpha=20 star_noise=1.5 gyro_noise=2; do
    "$cli" montecarlo --runs "$runs" --scenario paper --seed 1 --estimator batch ${e:+--error-scale "$e"} \
      --model-check-row 2>/dev/null
  done
  echo
  keep "### 4b." "## Reading the tables against issue 6's goals"
  cat <<'FOOT'
## Reading the tables against issue 6's goals

- *Honest*: the default (`batch`) must keep its mean NEES with P_β,total inside the band in every scenario,
  and its RMS error at most 1.1 × the bound (the RMS / bound column).
- *White noise only, RMS ≤ 0.5 × the paper's method*: compare table 2's rows. Per angle this cannot hold
  where half the paper's RMS is below the Cramér–Rao bound itself (ψ and ϑ on this trajectory: no unbiased
  estimator can do it); taken over the three angles together (the RMS of the error vector) it is the goal.
- The paper's own P_β (NEES own) is what SPEC §13 warns about: several times too small once the systematics are
  on, and too large with white noise only (neighbouring increments share an epoch and their errors partly
  cancel). Its total is honest with every error on.
- `weighted` and `robust` coincide when no increment is flagged.

## Reading table 4 against issue 17's goals

- *A right model*: at most 2 % of the runs flagged and the NEES unchanged in its band — the first row.
- *Cameras' stage-one errors 5× and 20× understated*: flagged in nearly every run, and the widening brings the
  NEES from outside the band back into it.
- *Gyro misalignment 3× understated*: **not met**. On the paper's trajectory the batch sees the symmetric
  misalignment in about 2 directions, each only in part, so T is a few χ² terms with weights
  9(1 − r) + r: no test at this false-alarm rate flags most such sessions, and the flagged runs' NEES is back
  in band while the others keep the header's too-small σ, so the mean NEES stays far outside. At 10× most
  runs are flagged. What the check cannot see it cannot widen: the skew part, which is what moves β, is
  widened only through the symmetric part it shares σ_φG with (SPEC §15).
- Too narrow a prior also shows in its neighbours (the scale factors fail with the misalignment and the
  other way round; understated star noise shows in the gyro rows too): the advice names every group that
  failed.
FOOT
  echo
  keep "## 5." ""
} >"$out.tmp"
mv "$out.tmp" "$out"
echo "wrote $out"
