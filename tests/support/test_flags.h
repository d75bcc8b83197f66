// The own flags of a long-form test (--seed N, --operations N, --kills N), after GoogleTest took its own.
#pragma once

#include <functional>
#include <map>
#include <string>

namespace astrocal::testing {

// Each flag of `setters` given as "--name=V" or "--name V" calls its setter with V; a flag without a value (a
// switch) is one whose setter is in `switches`. An unknown argument is printed with the flags known; false
// then.
bool ParseTestFlags(int argc, char** argv, const std::string& program,
                    const std::map<std::string, std::function<void(const std::string&)>>& setters,
                    const std::map<std::string, std::function<void()>>& switches = {});

}  // namespace astrocal::testing
