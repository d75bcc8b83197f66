// SPEC §5.5.
#include "astrocal/core/increment.h"

namespace astrocal {

Matrix3d StarIncrement(const Matrix3d& C_prev, const Matrix3d& C) {
  return C_prev.transpose() * C;
}

Matrix3d StarIncrementCovariance(const Matrix3d& A_avu, const Matrix3d& P_prev, const Matrix3d& P) {
  const Matrix3d out = P + A_avu.transpose() * P_prev * A_avu;
  return 0.5 * (out + out.transpose());
}

}  // namespace astrocal
