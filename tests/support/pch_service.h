// The headers the service-side test sources include (a real astrocal-server on loopback: gRPC, the generated
// messages, cpp-httplib, JSON), precompiled once per build for every test target that names PCH service in
// tests/CMakeLists.txt. Eigen comes before cpp-httplib: <resolv.h>, which it includes, defines `_res`, a name
// Eigen's kernels use. A test source still includes what it uses.
#pragma once

#include "pch_core.h"
// clang-format off
#include <atomic>
#include <mutex>
#include <thread>

#include <fmt/format.h>
#include <google/protobuf/util/json_util.h>
#include <grpcpp/grpcpp.h>

#include "astrocal/v1/calibration.grpc.pb.h"
#include <httplib.h>
// clang-format on
