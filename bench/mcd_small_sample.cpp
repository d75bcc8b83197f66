// SPEC §19: the two tables of core/src/type_check.cpp, measured by simulation. Each runs for minutes.
//   build/release/bench/astrocal_mcd_table         the small-sample factor (§19.1): for each n, sets of n
//   normal
//                                                   points of unit variance in 3-D, the mean over the sets of
//                                                   the estimate's mean variance (trace/3) without the factor
//                                                   (the factor is 1 over it)
//   build/release/bench/astrocal_mcd_table --dof   the degrees-of-freedom share e(n) (§19.2): for each n,
//   lines of
//                                                   n units and 4 000 new units each from the same normal;
//                                                   the e at which the T² test calls 1 % (0.1 %) of them
//                                                   outside
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <random>
#include <vector>

#include "astrocal/core/model_check.h"
#include "astrocal/core/type_check.h"

namespace {

using astrocal::Matrix3d;
using astrocal::Vector3d;

// The T² threshold at `level` for ν degrees of freedom: (ν − 2)/(3ν) T² is F(3, ν − 2).
double Threshold(double nu, double level) {
  double lo = 0, hi = 1e4;
  for (int k = 0; k < 80; ++k) {
    const double mid = 0.5 * (lo + hi);
    (astrocal::FisherSurvival(3, nu - 2, mid * (nu - 2) / (3 * nu)) > level ? lo : hi) = mid;
  }
  return hi;
}

void DegreesOfFreedom() {
  for (int n : {10, 12, 15, 20, 25, 30, 40, 50, 75, 100, 200}) {
    std::mt19937_64 rng(100 + n);
    std::normal_distribution<double> z;
    const int lines = n <= 50 ? 400 : 150;
    std::vector<std::vector<double>> d2(lines);
    std::vector<int> m(lines);
    for (int l = 0; l < lines; ++l) {
      std::vector<Vector3d> x;
      for (int i = 0; i < n; ++i) x.push_back(Vector3d(z(rng), z(rng), z(rng)));
      const auto r = astrocal::MinimumCovarianceDeterminant(x);
      const Matrix3d inverse = (r.covariance * (1 + 1.0 / r.inliers)).inverse();
      m[l] = r.inliers;
      for (int k = 0; k < 4000; ++k) {
        const Vector3d u(z(rng), z(rng), z(rng));
        d2[l].push_back((u - r.mean).dot(inverse * (u - r.mean)));
      }
      std::sort(d2[l].begin(), d2[l].end());
    }
    std::printf("    n %d:", n);
    for (double level : {1e-2, 1e-3}) {
      const auto rate = [&](double share) {
        double sum = 0;
        for (int l = 0; l < lines; ++l) {
          const double t = Threshold(std::max(share * (m[l] - 1), 2.5), level);
          sum += double(d2[l].end() - std::upper_bound(d2[l].begin(), d2[l].end(), t)) / d2[l].size();
        }
        return sum / lines;
      };
      double lo = 0.05, hi = 1.5;
      for (int k = 0; k < 30; ++k) (rate(0.5 * (lo + hi)) > level ? hi : lo) = 0.5 * (lo + hi);
      std::printf("  level %g: e %.3f", level, 0.5 * (lo + hi));
    }
    std::printf("\n");
    std::fflush(stdout);
  }
}

}  // namespace

int main(int argc, char** argv) {
  if (argc > 1 && std::strcmp(argv[1], "--dof") == 0) {
    DegreesOfFreedom();
    return 0;
  }
  std::mt19937_64 rng(2026);
  std::normal_distribution<double> z;
  for (int n : {10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20,  21,  22,  23,  24,  25,  26,  27,  28,  29,  30,
                32, 34, 36, 38, 40, 45, 50, 60, 70, 80, 100, 125, 150, 200, 250, 300, 400, 500, 700, 1000}) {
    const int sets = n <= 40 ? 6000 : n <= 100 ? 2500 : n <= 300 ? 800 : 200;
    double sum = 0, sum2 = 0;
    for (int r = 0; r < sets; ++r) {
      std::vector<Vector3d> x;
      for (int i = 0; i < n; ++i) x.push_back(Vector3d(z(rng), z(rng), z(rng)));
      const double v =
          astrocal::MinimumCovarianceDeterminant(x, /*small_sample_factor=*/false).covariance.trace() / 3;
      sum += v;
      sum2 += v * v;
    }
    const double mean = sum / sets;
    std::printf("    {%d, %.4f},  // ± %.4f (%d sets)\n", n, mean,
                std::sqrt((sum2 / sets - mean * mean) / sets), sets);
    std::fflush(stdout);
  }
}
