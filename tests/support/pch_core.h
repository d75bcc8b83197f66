// The third-party and standard headers the core-side test sources include, precompiled once per build for
// every test target that names PCH core in tests/CMakeLists.txt (CI time: GoogleTest, Eigen and
// nlohmann::json are parsed once, not once per source). A test source still includes what it uses.
#pragma once

#include <gtest/gtest.h>

#include <Eigen/Dense>
#include <Eigen/Geometry>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <memory>
#include <nlohmann/json.hpp>
#include <optional>
#include <random>
#include <set>
#include <sstream>
#include <string>
#include <vector>
