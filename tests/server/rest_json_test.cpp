// The REST bodies' JSON (issue 23): ReadProtoJson (server/src/proto_json.h), through ParseRequestBody,
// against the independent computation, protobuf 3.21's own JsonStringToMessage. Random messages of every
// request type (and of the responses, and of a message with every field kind calibration.proto does not use),
// printed by protobuf four ways, read the same by both; hand-written bodies: what both take (the same
// message), what both refuse (ours naming where and what), and what protobuf takes beyond JSON and the
// mapping, which ours refuses by design, a key given twice first; the peak of memory and the time for 16 MB
// ingest bodies.
#include "rest_json.h"

#include <google/protobuf/descriptor.pb.h>
#include <google/protobuf/dynamic_message.h>
#include <google/protobuf/io/coded_stream.h>
#include <google/protobuf/io/zero_copy_stream_impl_lite.h>
#include <google/protobuf/text_format.h>
#include <google/protobuf/util/field_comparator.h>
#include <google/protobuf/util/json_util.h>
#include <google/protobuf/util/message_differencer.h>
#include <gtest/gtest.h>
#include <malloc.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <iterator>
#include <limits>
#include <memory>
#include <new>
#include <optional>
#include <random>
#include <string>
#include <utility>
#include <vector>

#include "astrocal/v1/calibration.pb.h"
#include "proto_json.h"

// Every allocation through operator new is counted while g_counting is on: the bytes live now and at most.
namespace {
std::atomic<bool> g_counting{false};
std::atomic<int64_t> g_live{0}, g_peak{0};
void* Counted(void* p) {
  if (p != nullptr && g_counting.load(std::memory_order_relaxed)) {
    const int64_t live = g_live += static_cast<int64_t>(malloc_usable_size(p));
    for (int64_t peak = g_peak.load(); live > peak && !g_peak.compare_exchange_weak(peak, live);) {
    }
  }
  return p;
}
void Uncounted(void* p) {
  if (p != nullptr && g_counting.load(std::memory_order_relaxed))
    g_live -= static_cast<int64_t>(malloc_usable_size(p));
  std::free(p);
}
}  // namespace

void* operator new(std::size_t n) {
  if (void* p = Counted(std::malloc(n == 0 ? 1 : n))) return p;
  throw std::bad_alloc();
}
void* operator new[](std::size_t n) {
  return operator new(n);
}
void* operator new(std::size_t n, const std::nothrow_t&) noexcept {
  return Counted(std::malloc(n == 0 ? 1 : n));
}
void* operator new[](std::size_t n, const std::nothrow_t&) noexcept {
  return Counted(std::malloc(n == 0 ? 1 : n));
}
void operator delete(void* p) noexcept {
  Uncounted(p);
}
void operator delete[](void* p) noexcept {
  Uncounted(p);
}
void operator delete(void* p, std::size_t) noexcept {
  Uncounted(p);
}
void operator delete[](void* p, std::size_t) noexcept {
  Uncounted(p);
}

namespace astrocal::server {
namespace {

namespace pb = google::protobuf;
using Field = pb::FieldDescriptor;

// A message of every field kind calibration.proto does not use (the unsigned, zigzag and fixed integers,
// float, bytes, maps, a oneof, a message inside itself, a json_name of its own), built at run time.
constexpr const char* kAllKindsProto = R"pb(
  name: "astrocal_test/all_kinds.proto"
  package: "astrocal.test"
  syntax: "proto3"
  enum_type {
    name: "Color"
    value { name: "COLOR_UNSPECIFIED" number: 0 }
    value { name: "RED" number: 1 }
    value { name: "GREEN" number: 2 }
  }
  message_type {
    name: "Inner"
    field { name: "a" number: 1 label: LABEL_OPTIONAL type: TYPE_INT32 }
    field {
      name: "next"
      number: 2
      label: LABEL_OPTIONAL
      type: TYPE_MESSAGE
      type_name: ".astrocal.test.Inner"
    }
  }
  message_type {
    name: "All"
    field { name: "i32" number: 1 label: LABEL_OPTIONAL type: TYPE_INT32 }
    field { name: "i64" number: 2 label: LABEL_OPTIONAL type: TYPE_INT64 }
    field { name: "u32" number: 3 label: LABEL_OPTIONAL type: TYPE_UINT32 }
    field { name: "u64" number: 4 label: LABEL_OPTIONAL type: TYPE_UINT64 }
    field { name: "s32" number: 5 label: LABEL_OPTIONAL type: TYPE_SINT32 }
    field { name: "s64" number: 6 label: LABEL_OPTIONAL type: TYPE_SINT64 }
    field { name: "f32" number: 7 label: LABEL_OPTIONAL type: TYPE_FIXED32 }
    field { name: "f64" number: 8 label: LABEL_OPTIONAL type: TYPE_FIXED64 }
    field { name: "sf32" number: 9 label: LABEL_OPTIONAL type: TYPE_SFIXED32 }
    field { name: "sf64" number: 10 label: LABEL_OPTIONAL type: TYPE_SFIXED64 }
    field { name: "fl" number: 11 label: LABEL_OPTIONAL type: TYPE_FLOAT }
    field { name: "db" number: 12 label: LABEL_OPTIONAL type: TYPE_DOUBLE }
    field { name: "b" number: 13 label: LABEL_OPTIONAL type: TYPE_BOOL }
    field { name: "s" number: 14 label: LABEL_OPTIONAL type: TYPE_STRING }
    field { name: "by" number: 15 label: LABEL_OPTIONAL type: TYPE_BYTES }
    field { name: "color" number: 16 label: LABEL_OPTIONAL type: TYPE_ENUM type_name: ".astrocal.test.Color" }
    field {
      name: "inner"
      number: 17
      label: LABEL_OPTIONAL
      type: TYPE_MESSAGE
      type_name: ".astrocal.test.Inner"
    }
    field { name: "r_u64" number: 18 label: LABEL_REPEATED type: TYPE_UINT64 }
    field { name: "r_u32" number: 19 label: LABEL_REPEATED type: TYPE_UINT32 }
    field { name: "r_fl" number: 20 label: LABEL_REPEATED type: TYPE_FLOAT }
    field { name: "r_by" number: 21 label: LABEL_REPEATED type: TYPE_BYTES }
    field {
      name: "r_color"
      number: 22
      label: LABEL_REPEATED
      type: TYPE_ENUM
      type_name: ".astrocal.test.Color"
    }
    field {
      name: "r_inner"
      number: 23
      label: LABEL_REPEATED
      type: TYPE_MESSAGE
      type_name: ".astrocal.test.Inner"
    }
    field { name: "r_b" number: 24 label: LABEL_REPEATED type: TYPE_BOOL }
    field { name: "r_s" number: 25 label: LABEL_REPEATED type: TYPE_STRING }
    field { name: "r_sf64" number: 26 label: LABEL_REPEATED type: TYPE_SFIXED64 }
    field {
      name: "o_i32"
      number: 27
      label: LABEL_OPTIONAL
      type: TYPE_INT32
      oneof_index: 1
      proto3_optional: true
    }
    field {
      name: "o_inner"
      number: 28
      label: LABEL_OPTIONAL
      type: TYPE_MESSAGE
      type_name: ".astrocal.test.Inner"
      oneof_index: 2
      proto3_optional: true
    }
    field {
      name: "m_si"
      number: 30
      label: LABEL_REPEATED
      type: TYPE_MESSAGE
      type_name: ".astrocal.test.All.MSiEntry"
    }
    field {
      name: "m_is"
      number: 31
      label: LABEL_REPEATED
      type: TYPE_MESSAGE
      type_name: ".astrocal.test.All.MIsEntry"
    }
    field {
      name: "m_bi"
      number: 32
      label: LABEL_REPEATED
      type: TYPE_MESSAGE
      type_name: ".astrocal.test.All.MBiEntry"
    }
    field {
      name: "m_uc"
      number: 33
      label: LABEL_REPEATED
      type: TYPE_MESSAGE
      type_name: ".astrocal.test.All.MUcEntry"
    }
    field { name: "c1" number: 34 label: LABEL_OPTIONAL type: TYPE_INT32 oneof_index: 0 }
    field { name: "c2" number: 35 label: LABEL_OPTIONAL type: TYPE_STRING oneof_index: 0 }
    field {
      name: "c3"
      number: 36
      label: LABEL_OPTIONAL
      type: TYPE_MESSAGE
      type_name: ".astrocal.test.Inner"
      oneof_index: 0
    }
    field { name: "custom" number: 37 label: LABEL_OPTIONAL type: TYPE_INT32 json_name: "myName" }
    nested_type {
      name: "MSiEntry"
      options { map_entry: true }
      field { name: "key" number: 1 label: LABEL_OPTIONAL type: TYPE_STRING }
      field { name: "value" number: 2 label: LABEL_OPTIONAL type: TYPE_INT32 }
    }
    nested_type {
      name: "MIsEntry"
      options { map_entry: true }
      field { name: "key" number: 1 label: LABEL_OPTIONAL type: TYPE_INT32 }
      field { name: "value" number: 2 label: LABEL_OPTIONAL type: TYPE_STRING }
    }
    nested_type {
      name: "MBiEntry"
      options { map_entry: true }
      field { name: "key" number: 1 label: LABEL_OPTIONAL type: TYPE_BOOL }
      field {
        name: "value"
        number: 2
        label: LABEL_OPTIONAL
        type: TYPE_MESSAGE
        type_name: ".astrocal.test.Inner"
      }
    }
    nested_type {
      name: "MUcEntry"
      options { map_entry: true }
      field { name: "key" number: 1 label: LABEL_OPTIONAL type: TYPE_UINT64 }
      field {
        name: "value"
        number: 2
        label: LABEL_OPTIONAL
        type: TYPE_ENUM
        type_name: ".astrocal.test.Color"
      }
    }
    oneof_decl { name: "choice" }
    oneof_decl { name: "_o_i32" }
    oneof_decl { name: "_o_inner" }
  }
)pb";

// A new message of a type by name: astrocal.v1's, or "All" and "Inner" above.
std::unique_ptr<pb::Message> New(const std::string& type) {
  static pb::DescriptorPool* pool = [] {
    auto* p = new pb::DescriptorPool;
    pb::FileDescriptorProto file;
    if (!pb::TextFormat::ParseFromString(kAllKindsProto, &file) || p->BuildFile(file) == nullptr)
      std::abort();
    return p;
  }();
  static pb::DynamicMessageFactory* dynamic = new pb::DynamicMessageFactory(pool);
  if (const pb::Descriptor* d = pool->FindMessageTypeByName("astrocal.test." + type))
    return std::unique_ptr<pb::Message>(dynamic->GetPrototype(d)->New());
  const pb::Descriptor* d =
      pb::DescriptorPool::generated_pool()->FindMessageTypeByName("astrocal.v1." + type);
  if (d == nullptr) std::abort();
  return std::unique_ptr<pb::Message>(pb::MessageFactory::generated_factory()->GetPrototype(d)->New());
}

std::string DeterministicBytes(const pb::Message& m) {
  std::string bytes;
  {
    pb::io::StringOutputStream out(&bytes);
    pb::io::CodedOutputStream coded(&out);
    coded.SetSerializationDeterministic(true);
    m.SerializeToCodedStream(&coded);
  }
  return bytes;
}

// MessageDifferencer::Equals (NaN equal to NaN), and the same bytes.
::testing::AssertionResult Same(const pb::Message& theirs, const pb::Message& ours) {
  pb::util::DefaultFieldComparator comparator;
  comparator.set_treat_nan_as_equal(true);
  pb::util::MessageDifferencer differencer;
  differencer.set_field_comparator(&comparator);
  std::string report;
  differencer.ReportDifferencesToString(&report);
  if (!differencer.Compare(theirs, ours))
    return ::testing::AssertionFailure() << "protobuf's vs ours:\n" << report;
  if (DeterministicBytes(theirs) != DeterministicBytes(ours))
    return ::testing::AssertionFailure() << "the same fields, other bytes";
  return ::testing::AssertionSuccess();
}

pb::util::Status Protobuf(const std::string& body, pb::Message* m) {
  pb::util::JsonParseOptions options;
  options.ignore_unknown_fields = false;
  return pb::util::JsonStringToMessage(body, m, options);
}

// Random values of every kind, the extremes and the special ones often.
class Filler {
 public:
  Filler(uint64_t seed, double presence) : rng_(seed), presence_(presence) {}

  void Fill(pb::Message* m, int depth) {
    const pb::Descriptor* d = m->GetDescriptor();
    const pb::Reflection* r = m->GetReflection();
    for (int k = 0; k < d->field_count(); ++k) {
      const Field* f = d->field(k);
      if (f->cpp_type() == Field::CPPTYPE_MESSAGE && !f->is_map() && depth >= 3) continue;
      if (const pb::OneofDescriptor* o = f->real_containing_oneof();
          o != nullptr ? r->HasOneof(*m, o) || !Chance(0.3) : !Chance(presence_))
        continue;
      if (f->is_map()) {
        for (int n = Int(0, 3), e = 0; e < n; ++e) {
          pb::Message* entry = r->AddMessage(m, f);
          const Field* key = f->message_type()->map_key();
          switch (key->cpp_type()) {  // distinct keys: the entry's number
            case Field::CPPTYPE_STRING:
              entry->GetReflection()->SetString(entry, key, "k" + std::to_string(e) + Utf8());
              break;
            case Field::CPPTYPE_BOOL:
              entry->GetReflection()->SetBool(entry, key, e == 0);
              break;
            default:
              Put(entry, key, false, depth + 1, (e % 2 ? -1 : 1) * e * 1000003 + 5);
          }
          Put(entry, f->message_type()->map_value(), false, depth + 1);
          if (key->cpp_type() == Field::CPPTYPE_BOOL && e == 1) break;
        }
      } else if (f->is_repeated()) {
        for (int n = Int(0, 6), e = 0; e < n; ++e) Put(m, f, true, depth);
      } else {
        Put(m, f, false, depth);
      }
    }
  }

 private:
  int Int(int lo, int hi) { return std::uniform_int_distribution<int>(lo, hi)(rng_); }
  bool Chance(double p) { return std::bernoulli_distribution(p)(rng_); }
  template <typename T>
  T Pick(std::initializer_list<T> special) {
    if (Chance(0.4)) return special.begin()[Int(0, static_cast<int>(special.size()) - 1)];
    T v;
    const uint64_t bits = rng_() >> Int(0, 63);
    std::memcpy(&v, &bits, sizeof v);
    return v;
  }
  double Double() {
    constexpr double kInf = std::numeric_limits<double>::infinity();
    if (Chance(0.5)) return std::normal_distribution<double>(0, 1)(rng_) * std::pow(10.0, Int(-30, 30));
    const double d = Pick<double>({0.0, -0.0, 1.0, -3.0, 0.1, 1e21, 1e-310, 5e-324, 2.2250738585072014e-308,
                                   1.7976931348623157e308, -1.7976931348623157e308, 9007199254740993.0, kInf,
                                   -kInf, std::numeric_limits<double>::quiet_NaN()});
    return std::isnan(d) && Chance(0.9) ? 0.5 : d;  // random bits: NaN rarely
  }
  float Float() {
    if (Chance(0.5)) return static_cast<float>(Double());  // the overflowing ones become infinite
    const float f = Pick<float>({std::numeric_limits<float>::max(), -std::numeric_limits<float>::max(),
                                 std::numeric_limits<float>::min(), 1e-45f, 16777217.0f, -0.0f, 0.1f});
    return std::isnan(f) && Chance(0.9) ? 0.25f : f;
  }
  std::string Utf8() {
    static const char* kPieces[] = {"a",  "Z",  "0",      " ",      "\"",   "\\",   "/",    "\b",
                                    "\f", "\n", "\r",     "\t",     "\x01", "\x1f", "\x7f", "é",
                                    "ж",  "∑",  "\u2028", "\uFFFD", "星",   "😀",    "<",    "&"};
    std::string s;
    for (int n = Int(0, 10); n > 0; --n) s += kPieces[Int(0, static_cast<int>(std::size(kPieces)) - 1)];
    if (Chance(0.05)) s.push_back('\0');
    return s;
  }
  // A value for f (a map's key: `key`, so that the keys differ).
  void Put(pb::Message* m, const Field* f, bool add, int depth, std::optional<int64_t> key = std::nullopt) {
    const pb::Reflection* r = m->GetReflection();
    const auto u64 = [&] { return key ? static_cast<uint64_t>(*key) : Pick<uint64_t>({0, 1, UINT64_MAX}); };
    const auto i64 = [&] { return key ? *key : Pick<int64_t>({0, -1, INT64_MIN, INT64_MAX}); };
    switch (f->cpp_type()) {
      case Field::CPPTYPE_INT32: {
        const auto v = key ? static_cast<int32_t>(*key) : Pick<int32_t>({0, -1, INT32_MIN, INT32_MAX});
        return add ? r->AddInt32(m, f, v) : r->SetInt32(m, f, v);
      }
      case Field::CPPTYPE_INT64:
        return add ? r->AddInt64(m, f, i64()) : r->SetInt64(m, f, i64());
      case Field::CPPTYPE_UINT32: {
        const auto v = key ? static_cast<uint32_t>(*key) : Pick<uint32_t>({0, 1, UINT32_MAX});
        return add ? r->AddUInt32(m, f, v) : r->SetUInt32(m, f, v);
      }
      case Field::CPPTYPE_UINT64:
        return add ? r->AddUInt64(m, f, u64()) : r->SetUInt64(m, f, u64());
      case Field::CPPTYPE_DOUBLE:
        return add ? r->AddDouble(m, f, Double()) : r->SetDouble(m, f, Double());
      case Field::CPPTYPE_FLOAT:
        return add ? r->AddFloat(m, f, Float()) : r->SetFloat(m, f, Float());
      case Field::CPPTYPE_BOOL:
        return add ? r->AddBool(m, f, Chance(0.5)) : r->SetBool(m, f, Chance(0.5));
      case Field::CPPTYPE_ENUM: {
        const pb::EnumDescriptor* e = f->enum_type();
        const int v = Chance(0.1) ? Int(-5, 40) : e->value(Int(0, e->value_count() - 1))->number();
        return add ? r->AddEnumValue(m, f, v) : r->SetEnumValue(m, f, v);
      }
      case Field::CPPTYPE_STRING: {
        std::string s = Utf8();
        if (f->type() == Field::TYPE_BYTES)
          for (int n = Int(0, 9); n > 0; --n) s.push_back(static_cast<char>(Int(0, 255)));
        return add ? r->AddString(m, f, s) : r->SetString(m, f, s);
      }
      case Field::CPPTYPE_MESSAGE:
        return Fill(add ? r->AddMessage(m, f) : r->MutableMessage(m, f), depth + 1);
    }
  }

  std::mt19937_64 rng_;
  double presence_;
};

// Every type the REST routes read (the requests), the other messages of the service and the message of every
// kind: a random one printed by protobuf with proto names or json names, with and without the fields at their
// defaults, reads back to the same message in both parsers.
TEST(RestJson, RandomMessagesPrintedByProtobufReadTheSameInBothParsers) {
  const std::vector<std::string> types = {
      "OpenSessionRequest",  "IngestRequest", "FinishSessionRequest", "CancelSessionRequest",
      "OpenSessionResponse", "Progress",      "Calibration",          "All"};
  int compared = 0;
  for (const std::string& type : types) {
    for (uint64_t seed = 1; seed <= 120; ++seed) {
      Filler filler(seed * 7919 + type.size(), seed % 4 == 0 ? 1.0 : 0.6);  // every fourth: every field
      std::unique_ptr<pb::Message> original = New(type);
      filler.Fill(original.get(), 0);
      for (int way = 0; way < 4; ++way) {
        pb::util::JsonPrintOptions print;
        print.preserve_proto_field_names = (way & 1) != 0;
        print.always_print_primitive_fields = (way & 2) != 0;
        print.add_whitespace = seed % 3 == 0;
        print.always_print_enums_as_ints = seed % 5 == 0;
        std::string body;
        ASSERT_TRUE(pb::util::MessageToJsonString(*original, &body, print).ok());
        std::unique_ptr<pb::Message> theirs = New(type), ours = New(type);
        const pb::util::Status pst = Protobuf(body, theirs.get());
        ASSERT_TRUE(pst.ok()) << type << " " << pst.message() << "\n" << body;
        const Status st = ParseRequestBody(body, ours.get());
        ASSERT_TRUE(st.ok()) << type << " seed " << seed << ": " << st.message() << "\n" << body;
        ASSERT_TRUE(Same(*theirs, *ours)) << type << " seed " << seed << "\n" << body;
        ++compared;
      }
    }
  }
  EXPECT_EQ(compared, 8 * 120 * 4);
}

struct Body {
  std::string type;
  std::string json;
  std::string excerpt;  // of our message (refusals)
};

// Bodies both take, each with the same message.
TEST(RestJson, WhatBothTakeGivesTheSameMessage) {
  const std::vector<std::pair<std::string, std::string>> bodies = {
      // type, body
      {"IngestRequest", R"({})"},
      {"IngestRequest", " \t\r\n{ \"sequence\" : 1 } \n"},
      {"IngestRequest", R"({"sequence": "9223372036854775807", "session_id": "s-1"})"},
      {"IngestRequest", R"({"sequence": -9223372036854775808})"},
      {"IngestRequest", R"({"sequence": 1.0})"},
      {"IngestRequest", R"({"sequence": 1e2})"},
      {"IngestRequest", R"({"sequence": 100e-2})"},
      {"IngestRequest", R"({"sequence": -0})"},
      {"IngestRequest", R"({"sequence": "-0"})"},
      {"IngestRequest", R"({"sequence": "+7"})"},
      {"IngestRequest", R"({"sequence": "007"})"},
      {"IngestRequest", R"({"sequence": 9007199254740993.0})"},
      {"IngestRequest", R"({"sequence": -9.2233720368547758e18})"},
      {"IngestRequest", R"({"sequence": null, "session_id": null, "epochs": null, "imu": null})"},
      {"IngestRequest",
       R"({"imu": {"first_k": "5", "rho_rad": [1, -0, -0.0, "-0", "NaN", "Infinity", "-Infinity"]}})"},
      {"IngestRequest",
       R"({"imu": {"firstK": 5, "rhoRad": ["1e3", "-2.5E-3", 1e-400, "1e-400", 4.9e-324, 1e-310]}})"},
      {"IngestRequest",
       R"({"imu": {"rho_rad": [9007199254740993, 18446744073709551616, -9223372036854775809]}})"},
      {"IngestRequest", R"({"imu": {"rho_rad": [1.7976931348623157e308, 123456789012345678901234567890]}})"},
      {"IngestRequest", R"({"imu": {"rho_rad": []}, "epochs": []})"},
      {"IngestRequest",
       R"({"epochs": [{}, {"n": 2, "stars": [{}, {"camera": -2147483648, "sigma_rad": 0}]}]})"},
      {"IngestRequest", R"({"epochs": [{"stars": [{"sigma_rad": null, "hip": "12", "b": [0, 0.6, 0.8]}]}]})"},
      {"IngestRequest", R"({"epochs": [{"tS": 1.5, "enuRad": [1, 2, 3], "standRad": [0.1, 0.2]}]})"},
      {"IngestRequest",
       R"({"seq\u0075ence": 3, "session_id": "a\u0000b\ud83d\ude00\u00e9\/\"\\\b\f\n\r\t"})"},
      {"IngestRequest", "{\"session_id\": \"\xe6\x98\x9f \xf0\x9f\x98\x80 \\u2028\"}"},
      {"OpenSessionRequest",
       R"({"header": {"site": {"refractive_index": 1}, "stand": {"max_rate_rad_per_s": 0}}})"},
      {"OpenSessionRequest",
       R"({"header": {"site": {"refractiveIndex": null}, "cameras": [{"alphaRad": []}]}})"},
      {"OpenSessionRequest", R"({"sessionKey": "k", "targetSigmaArcsec": [2.5], "header": {}})"},
      {"CancelSessionRequest", R"({"reason": ""})"},
      {"OpenSessionResponse",
       R"({"state": "OPEN", "last_sample_k": 0, "lastEpochN": "7", "created": false})"},
      {"OpenSessionResponse", R"({"state": 2})"},
      {"OpenSessionResponse", R"({"state": 9})"},
      {"OpenSessionResponse", R"({"state": -1})"},
      {"OpenSessionResponse", R"({"state": 1e0})"},
      {"OpenSessionResponse", R"({"state": null, "created": null})"},
      {"Calibration", R"({"P_beta_rad2": [1], "PClbRad2": [2]})"},
      {"All",
       R"({"u32": 4294967295, "u64": "18446744073709551615", "f32": "4294967295", "sf64": "-9223372036854775808"})"},
      {"All", R"({"u32": -0, "u64": 1.8e19, "s32": "-7", "s64": -1e18, "i32": -2147483648.0})"},
      {"All",
       R"({"fl": 3.4028235e38, "r_fl": [3.4028234663852887e38, -3.4028235e38, 1e-46, 16777217, "NaN"]})"},
      {"All", R"({"rFl": ["3.4028234663852886e38", "-Infinity", 0.1, 9007199254740993]})"},
      {"All",
       R"({"by": "AQID", "r_by": ["AQI", "AQI=", "AQ==", "AQ", "", "-_8", "+/8=", "-_8=", "AQIDBA"]})"},
      {"All", R"({"by": "AQ\u003d="})"},
      {"All", R"({"color": "GREEN", "r_color": ["RED", 2, 9, -3]})"},
      {"All", R"({"rColor": null, "rInner": null, "rBy": []})"},
      {"All", R"({"o_i32": 0, "o_inner": {}})"},
      {"All", R"({"oI32": null, "oInner": null})"},
      {"All", R"({"inner": {"next": {"next": {"a": 1}}}, "r_inner": [{}, {"a": 1}]})"},
      {"All", R"({"m_si": {"a": 1, "b": "2", "": -1}, "m_is": {"1": "x", "-2": "y", "+3": "z", "04": "w"}})"},
      {"All", R"({"m_bi": {"true": {"a": 1}, "false": {}}, "mUc": {"18446744073709551615": "RED", "0": 2}})"},
      {"All", R"({"m_si": null, "m_bi": {}})"},
      {"All", R"({"c1": 0})"},
      {"All", R"({"c3": {}})"},
      {"All", R"({"c1": null, "c2": "x"})"},
      {"All", R"({"c2": "x", "c1": null})"},
      {"All", R"({"myName": 5})"},
      {"All", R"({"custom": 5})"},
      {"All", R"({"b": true, "r_b": [true, false]})"},
  };
  for (const auto& [type, body] : bodies) {
    std::unique_ptr<pb::Message> theirs = New(type), ours = New(type);
    const pb::util::Status pst = Protobuf(body, theirs.get());
    ASSERT_TRUE(pst.ok()) << body << ": protobuf: " << pst.message();
    const Status st = ParseRequestBody(body, ours.get());
    ASSERT_TRUE(st.ok()) << body << ": " << st.message();
    EXPECT_TRUE(Same(*theirs, *ours)) << body;
  }
}

// Bodies both refuse: ours says where and what.
TEST(RestJson, WhatBothRefuseOursRefusesSayingWhereAndWhat) {
  const std::string deep = [] {
    std::string s = "{\"inner\": ";
    for (int k = 0; k < 120; ++k) s += "{\"next\": ";
    return s + "{}" + std::string(120, '}') + "}";
  }();
  const std::vector<Body> bodies = {
      // Not JSON.
      {"IngestRequest", "",
       "is not a valid"},  // protobuf's "" (ours: the REST layer's empty body, checked below)
      {"IngestRequest", "  ", "$: expected a JSON object ({…}) of astrocal.v1.IngestRequest, found the end"},
      {"IngestRequest", "[]", "$: expected a JSON object"},
      {"IngestRequest", "null", "$: expected a JSON object"},
      {"IngestRequest", "\xef\xbb\xbf{}", "$: expected a JSON object"},
      {"IngestRequest", "{} x", "$: expected the end of the body after its object, found \"x\" (byte 3)"},
      {"IngestRequest", "{},", "expected the end of the body"},
      {"IngestRequest", R"({"sequence": 1} {})", "expected the end of the body"},
      {"IngestRequest", "{",
       "$: expected a key (a string in double quotes), found the end of the body (byte 1)"},
      {"IngestRequest", R"({,})", "$: expected a key"},
      {"IngestRequest", R"({"sequence" 1})",
       "$: expected ':' after the key \"sequence\", found \"1}\" (byte 12)"},
      {"IngestRequest", R"({"sequence": 1 "session_id": "x"})", "$: expected ',' or '}' after a value"},
      {"IngestRequest", R"({"imu": {"rho_rad": [1 2]}})",
       "$.imu.rho_rad[0]: expected ',' or ']' after a value"},
      {"IngestRequest", R"({"imu": {"rho_rad": [1, 2)",
       "$.imu.rho_rad[1]: expected ',' or ']' after a value, found the end"},
      {"IngestRequest", R"({"sequence": tru})", "$.sequence: expected an integer"},
      {"IngestRequest", R"({"imu": {"rho_rad": [tru]}})", "$.imu.rho_rad[0]: expected a number, found true"},
      {"IngestRequest", R"({"sequence": True})",
       "$.sequence: expected an integer (int64: a number, or its digits in a string), found \"True}\""},
      {"IngestRequest", R"({"session_id": "abc)", "$.session_id: the body ends inside a string"},
      {"IngestRequest", R"({"session_id": "\ud800"})",
       "$.session_id: \\ud800 is half of a UTF-16 surrogate pair, alone"},
      {"IngestRequest", R"({"session_id": "\ud800\u0041"})", "half of a UTF-16 surrogate pair"},
      {"IngestRequest", R"({"session_id": "\u00g9"})",
       "$.session_id: \\u is not followed by 4 hexadecimal digits"},
      {"IngestRequest", R"({"sequence": 010})", "$.sequence: \"010\" is not a JSON number"},
      {"IngestRequest", R"({"sequence": -01})", "is not a JSON number"},
      {"IngestRequest", R"({"sequence": 00})", "is not a JSON number"},
      {"IngestRequest", R"({"sequence": +1})", "$.sequence: expected an integer"},
      {"IngestRequest", R"({"sequence": .5})", "$.sequence: expected an integer"},
      {"IngestRequest", R"({"sequence": -})", "$.sequence: \"-\" is not a JSON number"},
      {"IngestRequest", R"({"sequence": 1e})", "$.sequence: \"1e\" is not a JSON number"},
      // Not the message.
      {"IngestRequest", R"({"unknown": 1})",
       "$: \"unknown\" is not a field of astrocal.v1.IngestRequest (its fields: session_id, sequence, "
       "epochs, imu)"},
      {"IngestRequest", R"({"imu": {"FirstK": 5}})",
       "$.imu: \"FirstK\" is not a field of astrocal.v1.ImuBatch"},
      {"IngestRequest", R"({"imu": {"first_K": 5}})", "is not a field of astrocal.v1.ImuBatch"},
      {"Calibration", R"({"pBetaRad2": [1]})", "$: \"pBetaRad2\" is not a field of astrocal.v1.Calibration"},
      {"IngestRequest", R"({"session_id": 5})", "$.session_id: expected a string, found a number"},
      {"IngestRequest", R"({"session_id": true})", "$.session_id: expected a string, found true"},
      {"IngestRequest", R"({"sequence": true})", "$.sequence: expected an integer"},
      {"IngestRequest", R"({"sequence": [1]})",
       "$.sequence: expected an integer (int64: a number, or its digits in a string), found an array"},
      {"IngestRequest", R"({"imu": []})", "$.imu: expected an object (astrocal.v1.ImuBatch), found an array"},
      {"IngestRequest", R"({"imu": "x"})",
       "$.imu: expected an object (astrocal.v1.ImuBatch), found a string"},
      {"IngestRequest", R"({"imu": {"rho_rad": [true]}})", "$.imu.rho_rad[0]: expected a number, found true"},
      {"IngestRequest", R"({"imu": {"rho_rad": [""]}})",
       "$.imu.rho_rad[0]: \"\" is not a number (double takes a number, or \"NaN\", \"Infinity\", "
       "\"-Infinity\")"},
      {"IngestRequest", R"({"imu": {"rho_rad": ["Infinity "]}})",
       "$.imu.rho_rad[0]: \"Infinity \" is not a number"},
      {"IngestRequest", R"({"imu": {"rho_rad": ["infinity"]}})", "is not a number"},
      {"IngestRequest", R"({"imu": {"rho_rad": ["-NaN"]}})", "is not a number"},
      {"IngestRequest", R"({"imu": {"rho_rad": [" 1"]}})", "$.imu.rho_rad[0]: \" 1\" is not a number"},
      {"IngestRequest", R"({"imu": {"rho_rad": ["1,5"]}})", "is not a number"},
      {"IngestRequest", R"({"imu": {"rho_rad": [1, 2, 1e400]}})",
       "$.imu.rho_rad[2]: 1e400 is beyond the range of a double"},
      {"IngestRequest", R"({"imu": {"rho_rad": [-1e400]}})",
       "$.imu.rho_rad[0]: -1e400 is beyond the range of a double"},
      {"IngestRequest", R"({"imu": {"rho_rad": ["1e400"]}})",
       "$.imu.rho_rad[0]: \"1e400\" is beyond the range of a double"},
      {"IngestRequest", R"({"epochs": [{}, {}, {}, {"stars": [{"b": [0, "x"]}]}]})",
       "$.epochs[3].stars[0].b[1]: \"x\" is not a number"},
      {"IngestRequest", R"({"epochs": [{"stars": [{"camera": 2147483648}]}]})",
       "$.epochs[0].stars[0].camera: 2147483648 is out of the range of int32 (-2147483648 to 2147483647)"},
      {"IngestRequest", R"({"epochs": [{"stars": [{"camera": 3000000000.0}]}]})",
       "3000000000.0 is out of the range of int32"},
      {"IngestRequest", R"({"epochs": [{"stars": [{"camera": "2147483648"}]}]})",
       "\"2147483648\" is out of the range of int32"},
      {"IngestRequest", R"({"sequence": 9223372036854775808})",
       "$.sequence: 9223372036854775808 is out of the range of int64"},
      {"IngestRequest", R"({"sequence": 9.2233720368547758e18})", "out of the range of int64"},
      {"IngestRequest", R"({"sequence": 1e19})", "out of the range of int64"},
      {"IngestRequest", R"({"sequence": "9223372036854775808"})", "out of the range of int64"},
      {"IngestRequest", R"({"sequence": 1.5})", "$.sequence: 1.5 is not a whole number, as int64 is"},
      {"IngestRequest", R"({"sequence": "1.0"})",
       "$.sequence: \"1.0\" is not an integer: int64 in a string is its decimal digits"},
      {"IngestRequest", R"({"sequence": "1e2"})", "is not an integer"},
      {"IngestRequest", R"({"sequence": " 1"})", "is not an integer"},
      {"IngestRequest", R"({"sequence": "1 "})", "is not an integer"},
      {"IngestRequest", R"({"sequence": "\t1"})", "is not an integer"},
      {"IngestRequest", R"({"sequence": "0x10"})", "is not an integer"},
      {"IngestRequest", R"({"sequence": ""})", "is not an integer"},
      {"IngestRequest", R"({"sequence": "Infinity"})", "is not an integer"},
      {"OpenSessionResponse", R"({"state": "NOPE"})",
       "$.state: \"NOPE\" is not a value of astrocal.v1.SessionState (SESSION_STATE_UNSPECIFIED, OPEN,"},
      {"OpenSessionResponse", R"({"state": "open"})", "is not a value of astrocal.v1.SessionState"},
      {"OpenSessionResponse", R"({"state": 1.5})", "$.state: 1.5 is not a whole number"},
      {"OpenSessionResponse", R"({"state": 2147483648})", "$.state: 2147483648 is out of the range"},
      {"OpenSessionResponse", R"({"state": true})",
       "$.state: expected a name of astrocal.v1.SessionState or its number, found true"},
      {"OpenSessionResponse", R"({"created": 1})", "$.created: expected true or false, found a number"},
      {"All", R"({"u32": -1})", "$.u32: -1 is out of the range of uint32 (0 to 4294967295)"},
      {"All", R"({"u32": 4294967296})", "out of the range of uint32"},
      {"All", R"({"u32": "-0"})", "$.u32: \"-0\" is not an integer"},
      {"All", R"({"u64": "-5"})", "is not an integer"},
      {"All", R"({"u64": 18446744073709551616})",
       "$.u64: 18446744073709551616 is out of the range of uint64"},
      {"All", R"({"u64": 1.8446744073709552e19})", "out of the range of uint64"},
      {"All", R"({"i32": -2147483649})", "out of the range of int32"},
      {"All", R"({"fl": 1e39})", "$.fl: 1e39 is beyond the range of a float"},
      {"All", R"({"fl": -1e39})", "beyond the range of a float"},
      {"All", R"({"fl": 3.4028235677973366e38})", "beyond the range of a float"},
      {"All", R"({"fl": 1e308})", "beyond the range of a float"},
      {"All", R"({"fl": "1e39"})", "$.fl: \"1e39\" is beyond the range of a float"},
      {"All", R"({"fl": "3.4028235e38"})", "beyond the range of a float"},
      {"All", R"({"by": "A"})", "$.by: \"A\" is not base64"},
      {"All", R"({"by": "+_8="})", "is not base64"},
      {"All", R"({"by": "AQ=A"})", "is not base64"},
      {"All", R"({"by": "AQ==AQ=="})", "is not base64"},
      {"All", R"({"by": " AQID"})", "is not base64"},
      {"All", R"({"by": "AQID\n"})", "is not base64"},
      {"All", R"({"by": "===="})", "is not base64"},
      {"All", R"({"by": "AQI=="})", "is not base64"},
      {"All", R"({"by": "AQ="})", "is not base64"},
      {"All", R"({"by": "AB=="})", "is not base64"},
      {"All", R"({"by": "AR"})", "is not base64"},
      {"All", R"({"by": "AQIDBA="})", "is not base64"},
      {"All", R"({"by": 5})", "$.by: expected a base64 string, found a number"},
      {"All", R"({"m_si": []})", "$.m_si: expected an object (a map), found an array"},
      {"All", R"({"m_si": {"a": 1, "a": 2}})", "the key \"a\" is given twice in the map at $.m_si"},
      {"All", R"({"m_is": {"1.0": "x"}})", "$.m_is[\"1.0\"]: \"1.0\" is not an integer"},
      {"All", R"({"m_is": {"x": "y"}})", "is not an integer"},
      {"All", R"({"m_is": {"2147483648": "x"}})", "out of the range of int32"},
      {"All", R"({"m_is": {" 1": "x"}})", "is not an integer"},
      {"All", R"({"m_uc": {"1": "BLUE"}})", "$.m_uc[\"1\"]: \"BLUE\" is not a value of astrocal.test.Color"},
      {"All", R"({"c1": 1, "c2": "x"})", "$.c2: \"c2\" and \"c1\" are both of the oneof choice: give one"},
      {"All", R"({"c3": {}, "c1": 0})", "are both of the oneof choice"},
      {"All", R"({"r_color": ["RED", "9"]})", "$.r_color[1]: \"9\" is not a value of astrocal.test.Color"},
      {"All", deep, "nested deeper than 64 objects and arrays"},
  };
  for (const Body& b : bodies) {
    std::unique_ptr<pb::Message> theirs = New(b.type), ours = New(b.type);
    EXPECT_FALSE(Protobuf(b.json, theirs.get()).ok()) << b.json << ": protobuf takes it";
    if (b.json.empty()) continue;  // the REST layer's: an empty body is every field at its default
    const Status st = ParseRequestBody(b.json, ours.get());
    ASSERT_FALSE(st.ok()) << b.json;
    EXPECT_EQ(st.code(), StatusCode::kInvalidArgument);
    const std::string prefix = "the request body is not a valid " + ours->GetTypeName() + " in JSON: ";
    EXPECT_EQ(st.message().rfind(prefix, 0), 0u) << st.message();
    EXPECT_NE(st.message().find(b.excerpt), std::string::npos) << b.json << "\n  " << st.message();
  }
  v1::IngestRequest empty;
  EXPECT_TRUE(ParseRequestBody("", &empty).ok());
}

// What protobuf 3.21 takes beyond RFC 8259 JSON or the proto3 mapping: ours refuses it, by design, saying
// why; a key given twice (by one name or by both) first, which protobuf takes with the last value winning or
// the two merged. Each is checked to be still taken by protobuf, so that this list says what differs.
TEST(RestJson, WhatProtobufTakesBeyondJsonAndTheMappingOursRefusesByDesign) {
  const std::string deep = [] {
    std::string s = "{\"inner\": ";
    for (int k = 0; k < 70; ++k) s += "{\"next\": ";
    return s + "{}" + std::string(70, '}') + "}";
  }();
  const std::vector<Body> bodies = {
      {"IngestRequest", R"({"sequence": 1, "sequence": 2})",
       "\"sequence\" is given twice in the object at $"},
      {"IngestRequest", R"({"epochs": [{}, {}, {"n": 1, "stars": [], "n": 1}]})",
       "\"n\" is given twice in the object at $.epochs[2]"},
      {"IngestRequest", R"({"imu": {"rho_rad": [1], "rhoRad": [2]}})",
       "\"rho_rad\" and \"rhoRad\" are one field, given twice in the object at $.imu"},
      {"IngestRequest", R"({"imu": {"first_k": 1}, "imu": {"rho_rad": [2]}})",
       "\"imu\" is given twice in the object at $"},
      {"IngestRequest", R"({"session_id": null, "session_id": "x"})", "\"session_id\" is given twice"},
      {"Calibration", R"({"P_beta_rad2": [1], "PBetaRad2": [2]})",
       "\"P_beta_rad2\" and \"PBetaRad2\" are one field"},
      {"All", R"({"custom": 1, "myName": 2})", "\"custom\" and \"myName\" are one field"},
      {"IngestRequest", R"({"session_id": 'x'})", "$.session_id: expected a string, found \"'x'}\""},
      {"IngestRequest", R"({session_id: "x"})",
       "$: expected a key (a string in double quotes), found \"session_id: \""},
      {"IngestRequest", R"({"sequence": 1,})", "$: a ',' before '}': JSON has no trailing comma (byte 15)"},
      {"IngestRequest", R"({"epochs": [{},]})", "$.epochs[0]: a ',' before ']': JSON has no trailing comma"},
      {"IngestRequest", R"({"session_id": "\x41"})", "$.session_id: the escape \\x is not JSON's"},
      {"IngestRequest", R"({"session_id": "\v"})", "the escape \\v is not JSON's"},
      {"IngestRequest", R"({"session_id": "\U00e9"})", "the escape \\U is not JSON's"},
      {"IngestRequest", "{\"session_id\": \"a\tb\"}",
       "$.session_id: a control character (U+0009) in a string: JSON escapes it (\\u0009)"},
      {"IngestRequest", "{\"sequence\":\f1}", "$.sequence: expected an integer"},
      {"IngestRequest", "{\"sequence\":\v1}", "$.sequence: expected an integer"},
      {"IngestRequest", R"({"sequence": 1.})", "$.sequence: \"1.\" is not a JSON number"},
      {"IngestRequest", R"({"imu": {"rho_rad": [01.5]}})", "$.imu.rho_rad[0]: \"01.5\" is not a JSON number"},
      {"IngestRequest", R"({"imu": {"rho_rad": 1}})",
       "$.imu.rho_rad: expected an array (a repeated field), found a number"},
      {"IngestRequest", R"({"epochs": {}})",
       "$.epochs: expected an array (a repeated field), found an object"},
      {"IngestRequest", R"({"imu": {"rho_rad": [1, null, 2]}})",
       "$.imu.rho_rad[1]: null inside an array: leave the element out"},
      {"IngestRequest", R"({"epochs": [null]})", "$.epochs[0]: null inside an array"},
      {"IngestRequest", R"({"imu": {"rho_rad": ["0x10"]}})", "$.imu.rho_rad[0]: \"0x10\" is not a number"},
      {"IngestRequest", R"({"imu": {"rho_rad": ["0x1p3", "+1", "1.", ".5", "01", "\t1", "1\n"]}})",
       "\"0x1p3\" is not a number"},
      {"IngestRequest", R"({"imu": {"rho_rad": ["+1"]}})", "\"+1\" is not a number"},
      {"IngestRequest", R"({"imu": {"rho_rad": [".5"]}})", "\".5\" is not a number"},
      {"IngestRequest", R"({"imu": {"rho_rad": ["\t1"]}})", "\"\\t1\" is not a number"},
      {"OpenSessionResponse", R"({"created": "true"})", "$.created: expected true or false, found a string"},
      {"OpenSessionResponse", R"({"state": "2"})",
       "$.state: \"2\" is not a value of astrocal.v1.SessionState"},
      {"All", R"({"color": "+1"})", "\"+1\" is not a value of astrocal.test.Color"},
      {"All", R"({"m_si": {"a": null}})", "$.m_si[\"a\"]: null as a map's value: leave the entry out"},
      {"All", R"({"m_bi": {"True": {}}})", "$.m_bi[\"True\"]: a bool map's key is \"true\" or \"false\""},
      {"All", R"({"m_bi": {"1": {}}})", "a bool map's key is \"true\" or \"false\""},
      {"All", R"({"m_is": {"1": "x", "01": "y"}})", "the key \"01\" is given twice in the map at $.m_is"},
      {"All", deep, "$.inner.next.next"},
  };
  for (const Body& b : bodies) {
    std::unique_ptr<pb::Message> theirs = New(b.type), ours = New(b.type);
    const pb::util::Status pst = Protobuf(b.json, theirs.get());
    EXPECT_TRUE(pst.ok()) << b.json << ": protobuf no longer takes it: " << pst.message();
    const Status st = ParseRequestBody(b.json, ours.get());
    ASSERT_FALSE(st.ok()) << b.json;
    EXPECT_NE(st.message().find(b.excerpt), std::string::npos) << b.json << "\n  " << st.message();
  }
}

// The measure of one parse of an IngestRequest body: its time, the peak of the bytes allocated through it
// (the message's own included) and the bytes the message keeps.
struct Measure {
  double seconds = 0;
  int64_t peak = 0;
  int64_t kept = 0;
};

template <typename Parse>
Measure Measured(v1::IngestRequest* m, const Parse& parse) {
  g_live = 0;
  g_peak = 0;
  g_counting = true;
  const auto start = std::chrono::steady_clock::now();
  parse(m);
  Measure r;
  r.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  r.kept = g_live.load();
  g_counting = false;
  r.peak = g_peak.load();
  return r;
}

// A 16 MB ingest body each way: numbers as a station prints them (17 digits) and short numbers (the tester's
// worst case, where the message itself is 4 times the body): ours allocates the message and nothing more;
// both read the same message.
TEST(RestJson, A16MbIngestBodyTakesTheMessageAndNoMoreInMemory) {
  v1::IngestRequest warm;  // protobuf's type resolver, built once, is not the body's
  ASSERT_TRUE(Protobuf(R"({"sequence": 1})", &warm).ok());
  for (const bool short_numbers : {false, true}) {
    v1::IngestRequest r;
    r.set_session_id("s-00000000000000f0");
    r.set_sequence(7);
    std::mt19937_64 rng(23);
    std::normal_distribution<double> noise(0.0, 1e-3);
    r.mutable_imu()->set_first_k(100);
    for (int k = 0; k < (short_numbers ? 8'000'000 : 700'000); ++k)
      r.mutable_imu()->add_rho_rad(short_numbers ? k % 10 : noise(rng));
    for (int n = 0; n < (short_numbers ? 0 : 24); ++n) {
      v1::Epoch* e = r.add_epochs();
      e->set_n(n);
      e->set_t_s(n * 0.5);
      for (int s = 0; s < 6; ++s) {
        v1::Star* star = e->add_stars();
        star->set_camera(1);
        for (int k = 0; k < 3; ++k) {
          star->add_b(noise(rng));
          star->add_r(noise(rng));
        }
        star->set_hip(1234 + s);
      }
    }
    pb::util::JsonPrintOptions print;
    print.preserve_proto_field_names = true;
    std::string body;
    ASSERT_TRUE(pb::util::MessageToJsonString(r, &body, print).ok());
    ASSERT_GT(body.size(), 15'000'000u);
    ASSERT_LE(body.size(), 16u << 20);  // limits.max_message_bytes
    r.Clear();

    v1::IngestRequest theirs, ours;
    const Measure p = Measured(&theirs, [&](v1::IngestRequest* m) { ASSERT_TRUE(Protobuf(body, m).ok()); });
    const Measure o =
        Measured(&ours, [&](v1::IngestRequest* m) { ASSERT_TRUE(ParseRequestBody(body, m).ok()); });
    ASSERT_TRUE(Same(theirs, ours));
    const double mb = 1e-6, n = static_cast<double>(body.size());
    std::printf(
        "%s body, %.1f MB (%d numbers): protobuf %.3f s, peak %.1f MB (%.2f x the body), message %.1f MB;"
        " ours %.3f s, peak %.1f MB (%.2f x), message %.1f MB\n",
        short_numbers ? "short numbers" : "17-digit numbers", n * mb, ours.imu().rho_rad_size(), p.seconds,
        p.peak * mb, p.peak / n, p.kept * mb, o.seconds, o.peak * mb, o.peak / n, o.kept * mb);
    // Ours: the message, nothing more (the scratch strings are bytes); protobuf's: up to 20 times the body.
    EXPECT_LE(o.peak, o.kept + (1 << 20));
    EXPECT_LE(o.peak, p.peak);
    if (short_numbers) {
      EXPECT_LT(3 * o.peak, p.peak);
    } else {
      EXPECT_LE(static_cast<double>(o.peak), 2.0 * n);
    }
  }
}

}  // namespace
}  // namespace astrocal::server

namespace astrocal::server {
namespace {

// The field a body's fault is in (google.rpc.BadRequest's path: the JSON path without "$."), for the REST
// error's field violation; none for a fault of the body as a whole.
TEST(RestJsonField, ABodysFaultNamesItsFieldAsAPathIntoTheRequest) {
  const std::vector<std::pair<std::string, std::string>> cases = {
      {R"({"epochs": [{}, {}, {"t_s": "soon"}]})", "epochs[2].t_s"},
      {R"({"epochs": [{"stars": [{"b": [1, 2, "x"]}]}]})", "epochs[0].stars[0].b[2]"},
      {R"({"imu": {"first_k": 1.5}})", "imu.first_k"},
      {R"({"colour": 1})", "colour"},
      {R"([1, 2])", ""},
      {R"({"sequence": 1} trailing)", ""},
  };
  for (const auto& [body, field] : cases) {
    v1::IngestRequest request;
    const Status st = ParseRequestBody(body, &request);
    ASSERT_EQ(st.code(), StatusCode::kInvalidArgument) << body;
    EXPECT_EQ(st.field(), field) << body << ": " << st.message();
  }
}

}  // namespace
}  // namespace astrocal::server
