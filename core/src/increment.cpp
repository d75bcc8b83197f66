// SPEC §5.5.
#include "astrocal/core/increment.h"

#include "astrocal/core/covariance.h"

namespace astrocal {

Matrix3d StarIncrement(const Matrix3d& C_prev, const Matrix3d& C) {
  return C_prev.transpose() * C;
}

Matrix3d StarIncrementCovariance(const Matrix3d& A_avu, const Matrix3d& P_prev, const Matrix3d& P) {
  return Symmetrized(P + A_avu.transpose() * P_prev * A_avu);
}

}  // namespace astrocal
