#include "repeated_keys.h"

#include <fmt/format.h>

#include <algorithm>
#include <string>
#include <string_view>
#include <vector>

namespace astrocal::format::internal {

namespace {

using simdjson::dom::array;
using simdjson::dom::element;
using simdjson::dom::element_type;
using simdjson::dom::object;

// One step from a record to the object holding the key: a member of an object, or an element of an array.
struct PathStep {
  std::string_view key;  // empty for an element of an array
  int64_t index = -1;    // the element's position, -1 for a member
};

bool Nested(element e) {
  return e.type() == element_type::OBJECT || e.type() == element_type::ARRAY;
}

// True when an object in e (at any depth) has a key twice: *key is that key, *path the way to its object,
// innermost step first. Objects of up to 16 keys are compared pairwise (the first repeat in their order),
// larger ones sorted, so that a hostile object of 10⁶ keys costs n log n, not n².
bool FindRepeatedKey(element e, std::vector<PathStep>* path, std::string_view* key) {
  if (array arr; !e.get_array().get(arr)) {
    int64_t i = 0;
    for (element x : arr) {
      if (Nested(x) && FindRepeatedKey(x, path, key)) {
        path->push_back({{}, i});
        return true;
      }
      ++i;
    }
    return false;
  }
  object obj;
  if (e.get_object().get(obj)) return false;
  constexpr size_t kPairwise = 16;
  std::string_view first[kPairwise];
  std::vector<std::string_view> all;
  size_t count = 0;
  for (auto field : obj) {
    if (count < kPairwise) {
      for (size_t i = 0; i < count; ++i) {
        if (first[i] == field.key) {
          *key = field.key;
          return true;
        }
      }
      first[count] = field.key;
    } else {
      if (all.empty()) all.assign(first, first + kPairwise);
      all.push_back(field.key);
    }
    ++count;
  }
  std::sort(all.begin(), all.end());
  if (auto twice = std::adjacent_find(all.begin(), all.end()); twice != all.end()) {
    *key = *twice;
    return true;
  }
  for (auto field : obj) {
    if (Nested(field.value) && FindRepeatedKey(field.value, path, key)) {
      path->push_back({field.key, -1});
      return true;
    }
  }
  return false;
}

// A key as the messages name it: plain when it is a word of the format, else quoted with escapes.
std::string KeyName(std::string_view key) {
  const bool plain = !key.empty() && std::all_of(key.begin(), key.end(), [](char c) {
    return (c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '_';
  });
  return plain ? std::string(key) : Quoted(key);
}

std::string RecordName(object record) {
  std::string_view type;
  if (record["type"].get_string().get(type)) return "record";
  int64_t number = 0;
  if (type == "epoch" && !record["n"].get_int64().get(number)) return fmt::format("epoch {}", number);
  if (type == "imu" && !record["k"].get_int64().get(number)) return fmt::format("imu k={}", number);
  if (type == "header" || type == "epoch" || type == "imu" || type == "truth" || type == "end")
    return std::string(type);
  return "record of type " + Quoted(type);
}

}  // namespace

Status NoRepeatedKeys(element record) {
  std::vector<PathStep> path;
  std::string_view key;
  if (!FindRepeatedKey(record, &path, &key)) return Status::Ok();
  object obj;
  std::string where = record.get_object().get(obj) ? "record" : RecordName(obj);
  for (size_t i = path.size(); i-- > 0;) {
    const PathStep& step = path[i];
    if (step.index >= 0) {
      where += fmt::format("[{}]", step.index);
    } else if (i > 0 && path[i - 1].index >= 0 && (step.key == "cameras" || step.key == "stars")) {
      // The names of the other messages: "camera 1", "star 3" (counted from 0, as in the array).
      where += fmt::format(": {} {}", step.key == "cameras" ? "camera" : "star", path[i - 1].index);
      --i;
    } else {
      where += ": " + KeyName(step.key);
    }
  }
  return InvalidArgument(fmt::format(
      "{}: {} is given twice; a key appears once in an object (JSON readers differ in which one they take)",
      where, Quoted(key)));
}

}  // namespace astrocal::format::internal
