#include "storage.h"

#include "astrocal/report/report.h"

namespace astrocal::server {

std::string NowUtc() {
  return report::UtcNow();  // one clock text for the reports and the storage
}

}  // namespace astrocal::server
