// The third-party and standard headers most of the command line's sources include (CLI11 above all),
// precompiled once per build for astrocal_cli_lib and astrocal (client/CMakeLists.txt; CI time). A source
// still includes what it uses.
#pragma once

#include <fmt/format.h>
#include <grpcpp/grpcpp.h>

#include <CLI/CLI.hpp>
#include <Eigen/Dense>
#include <chrono>
#include <cstdint>
#include <fstream>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <vector>

#include "astrocal/v1/calibration.grpc.pb.h"
