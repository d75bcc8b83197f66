// The simulator's own helpers: its runs over worker threads (the calling thread one of them), quantiles.
#pragma once

#include <algorithm>
#include <atomic>
#include <cmath>
#include <functional>
#include <thread>
#include <vector>

namespace astrocal::sim {

// work(i) for every i in [0, count), each once, on `threads` threads (at least 1: this one).
inline void ForEachIndex(int count, int threads, const std::function<void(int)>& work) {
  std::atomic<int> next{0};
  const auto worker = [&] {
    for (int i = next++; i < count; i = next++) work(i);
  };
  std::vector<std::thread> pool;
  for (int t = 1; t < std::min(std::max(threads, 1), std::max(count, 1)); ++t) pool.emplace_back(worker);
  worker();
  for (std::thread& t : pool) t.join();
}

// The p-quantile of v by linear interpolation between its order statistics (NaN when v is empty).
inline double Quantile(std::vector<double> v, double p) {
  if (v.empty()) return std::nan("");
  std::sort(v.begin(), v.end());
  const double pos = p * static_cast<double>(v.size() - 1);
  const size_t i = static_cast<size_t>(std::floor(pos));
  const double f = pos - static_cast<double>(i);
  return i + 1 < v.size() ? v[i] * (1.0 - f) + v[i + 1] * f : v[i];
}

}  // namespace astrocal::sim
