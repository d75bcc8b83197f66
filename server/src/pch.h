// The third-party and standard headers most of the server's sources include, precompiled once per build for
// astrocal_server_lib and astrocal-server (server/CMakeLists.txt; CI time). A source still includes what it
// uses.
#pragma once

#include <fmt/format.h>
#include <grpcpp/grpcpp.h>
#include <spdlog/spdlog.h>

#include <Eigen/Dense>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <fstream>
#include <map>
#include <memory>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "astrocal/v1/calibration.grpc.pb.h"
