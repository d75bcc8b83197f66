// What was built (issue 27): the version, the git commit, whether the tracked files differed from it, and the
// build date. The two programs print it with --version and the server stores it as a calibration's
// estimator_version. Only the programs link astrocal_build_info (generated at each build by
// cmake/build_info.cmake), so that a new commit relinks them and nothing else.
#pragma once

#include <string>

#include "astrocal/core/version.h"

namespace astrocal {

const char* BuildCommit();  // 12 hex digits, or "unknown" outside a git checkout
bool BuildDirty();          // the tracked files differed from the commit
const char* BuildDate();    // "YYYY-MM-DD", UTC

// "0.3.0 (commit 1a2b3c4d5e6f, dirty, built 2026-12-21)".
inline std::string VersionLine() {
  return std::string(kVersion) + " (commit " + BuildCommit() + (BuildDirty() ? ", dirty" : "") + ", built " +
         BuildDate() + ")";
}

}  // namespace astrocal
