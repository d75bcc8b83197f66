#include "test_flags.h"

#include <cstdio>

namespace astrocal::testing {

bool ParseTestFlags(int argc, char** argv, const std::string& program,
                    const std::map<std::string, std::function<void(const std::string&)>>& setters,
                    const std::map<std::string, std::function<void()>>& switches) {
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    const size_t eq = a.find('=');
    const std::string name = a.substr(0, eq);
    if (auto s = switches.find(a); s != switches.end()) {
      s->second();
    } else if (auto f = setters.find(name); f != setters.end() && eq != std::string::npos) {
      f->second(a.substr(eq + 1));
    } else if (f != setters.end() && i + 1 < argc) {
      f->second(argv[++i]);
    } else {
      std::string known;
      for (const auto& [n, set] : setters) known += " " + n + " N";
      for (const auto& [n, set] : switches) known += " " + n;
      std::fprintf(stderr, "%s: unknown argument %s (its flags:%s)\n", program.c_str(), a.c_str(),
                   known.c_str());
      return false;
    }
  }
  return true;
}

}  // namespace astrocal::testing
