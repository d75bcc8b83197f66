#include "proto_json.h"

#include <fmt/format.h>
#include <google/protobuf/descriptor.h>

#include <algorithm>
#include <charconv>
#include <climits>
#include <cmath>
#include <limits>
#include <set>
#include <string>
#include <type_traits>
#include <utility>
#include <vector>

#include "json_cursor.h"

namespace astrocal::server {
namespace {

namespace pb = google::protobuf;
using Field = pb::FieldDescriptor;
using json::Number;

bool IsWellKnown(const pb::Descriptor* d) {
  return d->well_known_type() != pb::Descriptor::WELLKNOWNTYPE_UNSPECIFIED;
}

template <typename Named>
std::string Names(int count, const Named& named) {
  std::string names;
  for (int k = 0; k < count; ++k) names += (k ? ", " : "") + named(k)->name();
  return names;
}

// What a field takes, for "expected …, found …".
std::string Takes(const Field* f) {
  switch (f->cpp_type()) {
    case Field::CPPTYPE_MESSAGE:
      return "an object (" + f->message_type()->full_name() + ")";
    case Field::CPPTYPE_STRING:
      return f->type() == Field::TYPE_BYTES ? "a base64 string" : "a string";
    case Field::CPPTYPE_BOOL:
      return "true or false";
    case Field::CPPTYPE_ENUM:
      return "a name of " + f->enum_type()->full_name() + " or its number";
    case Field::CPPTYPE_DOUBLE:
    case Field::CPPTYPE_FLOAT:
      return "a number";
    default:
      return fmt::format("an integer ({}: a number, or its digits in a string)", f->type_name());
  }
}

// Reserves a repeated number field for n more elements. Reflection reserves only through
// MutableRepeatedField, deprecated for taking the element type on trust: the caller has matched it to the
// field's cpp_type.
template <typename T>
void ReserveAs(pb::Message* m, const pb::Reflection* r, const Field* f, size_t n) {
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wdeprecated-declarations"
  pb::RepeatedField<T>* field = r->MutableRepeatedField<T>(m, f);
#pragma GCC diagnostic pop
  field->Reserve(static_cast<int>(std::min<size_t>(static_cast<size_t>(field->size()) + n, INT_MAX / 2)));
}

// The descriptor's walk over the cursor's text: each function reads the value where the cursor stands into
// its field, or fails (false, the cursor's error set).
class Reader {
 public:
  Reader(std::string_view text, const ProtoJsonOptions& options) : in_(text), max_depth_(options.max_depth) {}

  bool Document(pb::Message* m) {
    if (IsWellKnown(m->GetDescriptor()))
      return in_.Fail(m->GetTypeName() + " is a well-known type, which this reader does not take");
    in_.Space();
    if (!in_.At('{'))
      return in_.Syntax(
          fmt::format("expected a JSON object ({{…}}) of {}, found {}", m->GetTypeName(), in_.Found()));
    if (!Object(m)) return false;
    in_.Space();
    return in_.AtEnd() || in_.Syntax("expected the end of the body after its object, found " + in_.Found());
  }
  const std::string& error() const { return in_.error(); }
  const std::string& error_field() const { return in_.error_field(); }

 private:
  bool Enter() {
    return ++depth_ <= max_depth_ ||
           in_.Fail(fmt::format("nested deeper than {} objects and arrays", max_depth_));
  }
  bool Expected(const Field* f) {
    return in_.Fail(fmt::format("expected {}, found {}", Takes(f), in_.Kind()));
  }
  bool Key(std::string_view* key) {
    if (!in_.At('"')) return in_.Syntax("expected a key (a string in double quotes), found " + in_.Found());
    if (!in_.String(key, &key_scratch_)) return false;
    in_.Space();
    if (!in_.At(':'))
      return in_.Syntax(fmt::format("expected ':' after the key {}, found {}", Quoted(*key), in_.Found()));
    in_.Skip();
    in_.Space();
    return true;
  }

  bool Object(pb::Message* m);
  bool Value(pb::Message* m, const pb::Reflection* r, const Field* f, const std::string& name);
  bool Array(pb::Message* m, const pb::Reflection* r, const Field* f);
  bool Map(pb::Message* m, const pb::Reflection* r, const Field* f);
  bool MapKey(pb::Message* entry, const Field* f, const std::string& key, std::string* canonical);
  bool Element(pb::Message* m, const pb::Reflection* r, const Field* f, bool add);
  template <typename T>
  bool Integer(const Field* f, T* out);
  template <typename T>
  bool IntegerOf(const Number& n, const Field* f, T* out);
  template <typename T>
  bool IntegerOfString(std::string_view s, const Field* f, T* out);
  template <typename T>
  bool Floating(const Field* f, T* out);
  bool Enum(const Field* f, int* out);
  void Reserve(pb::Message* m, const pb::Reflection* r, const Field* f);

  json::Cursor in_;
  const int max_depth_;
  int depth_ = 0;
  std::vector<const std::string*> seen_;  // per open object, the key each field was given under
  std::string key_scratch_, value_scratch_;
};

bool Reader::Object(pb::Message* m) {
  if (!Enter()) return false;
  const pb::Descriptor* d = m->GetDescriptor();
  const pb::Reflection* r = m->GetReflection();
  const size_t base = seen_.size();
  seen_.resize(base + static_cast<size_t>(d->field_count()), nullptr);
  bool more = false;
  for (in_.Open('}', &more); more;) {
    std::string_view key;
    if (!Key(&key)) return false;
    const Field* f = nullptr;
    for (int k = 0; k < d->field_count() && f == nullptr; ++k)
      if (key == d->field(k)->name() || key == d->field(k)->json_name()) f = d->field(k);
    if (f == nullptr)
      return in_.FailAtKey(
          key, fmt::format("{} is not a field of {} (its fields: {})", Quoted(key), d->full_name(),
                           Names(d->field_count(), [d](int k) { return d->field(k); })));
    const std::string& name = key == f->name() ? f->name() : f->json_name();
    const size_t slot = base + static_cast<size_t>(f->index());
    if (seen_[slot] != nullptr)
      return in_.FailWith(*seen_[slot] == name
                              ? fmt::format("{} is given twice in the object at {}", Quoted(name), in_.Path())
                              : fmt::format("{} and {} are one field, given twice in the object at {}",
                                            Quoted(*seen_[slot]), Quoted(name), in_.Path()));
    seen_[slot] = &name;
    in_.steps().push_back({name});
    if (!Value(m, r, f, name)) return false;
    in_.steps().pop_back();
    if (!in_.Next('}', &more)) return false;
  }
  seen_.resize(base);
  --depth_;
  return true;
}

bool Reader::Value(pb::Message* m, const pb::Reflection* r, const Field* f, const std::string& name) {
  if (in_.At('n')) return in_.Literal("null");  // the field's default: nothing is set
  if (f->is_map()) return Map(m, r, f);
  if (f->is_repeated()) return Array(m, r, f);
  if (const pb::OneofDescriptor* o = f->real_containing_oneof(); o != nullptr && r->HasOneof(*m, o))
    return in_.Fail(fmt::format("{} and {} are both of the oneof {}: give one", Quoted(name),
                                Quoted(r->GetOneofFieldDescriptor(*m, o)->name()), o->name()));
  return Element(m, r, f, false);
}

bool Reader::Array(pb::Message* m, const pb::Reflection* r, const Field* f) {
  if (!in_.At('[')) return in_.Fail("expected an array (a repeated field), found " + in_.Kind());
  if (!Enter()) return false;
  Reserve(m, r, f);
  in_.steps().push_back({{}, 0});
  bool more = false;
  for (in_.Open(']', &more); more; ++in_.steps().back().index) {
    if (in_.At('n')) return in_.Literal("null") && in_.Fail("null inside an array: leave the element out");
    if (!Element(m, r, f, true) || !in_.Next(']', &more)) return false;
  }
  in_.steps().pop_back();
  --depth_;
  return true;
}

bool Reader::Map(pb::Message* m, const pb::Reflection* r, const Field* f) {
  if (!in_.At('{')) return in_.Fail("expected an object (a map), found " + in_.Kind());
  if (!Enter()) return false;
  std::set<std::string> keys;
  bool more = false;
  for (in_.Open('}', &more); more;) {
    std::string_view view;
    if (!Key(&view)) return false;
    const std::string key(view);
    in_.steps().push_back({key, -1, true});
    if (in_.At('n')) return in_.Literal("null") && in_.Fail("null as a map's value: leave the entry out");
    pb::Message* entry = r->AddMessage(m, f);
    std::string canonical;
    if (!MapKey(entry, f->message_type()->map_key(), key, &canonical)) return false;
    if (!keys.insert(canonical).second) {
      in_.steps().pop_back();
      return in_.FailWith(fmt::format("the key {} is given twice in the map at {}", Quoted(key), in_.Path()));
    }
    if (!Element(entry, entry->GetReflection(), f->message_type()->map_value(), false)) return false;
    in_.steps().pop_back();
    if (!in_.Next('}', &more)) return false;
  }
  --depth_;
  return true;
}

bool Reader::MapKey(pb::Message* entry, const Field* f, const std::string& key, std::string* canonical) {
  const pb::Reflection* r = entry->GetReflection();
  *canonical = key;
  switch (f->cpp_type()) {
    case Field::CPPTYPE_STRING:
      r->SetString(entry, f, key);
      return true;
    case Field::CPPTYPE_BOOL:
      if (key != "true" && key != "false") return in_.Fail("a bool map's key is \"true\" or \"false\"");
      r->SetBool(entry, f, key == "true");
      return true;
#define ASTROCAL_MAP_KEY(CPPTYPE, T, SETTER)        \
  case Field::CPPTYPE: {                            \
    T v{};                                          \
    if (!IntegerOfString(key, f, &v)) return false; \
    r->SETTER(entry, f, v);                         \
    *canonical = std::to_string(v);                 \
    return true;                                    \
  }
      ASTROCAL_MAP_KEY(CPPTYPE_INT32, int32_t, SetInt32)
      ASTROCAL_MAP_KEY(CPPTYPE_INT64, int64_t, SetInt64)
      ASTROCAL_MAP_KEY(CPPTYPE_UINT32, uint32_t, SetUInt32)
      ASTROCAL_MAP_KEY(CPPTYPE_UINT64, uint64_t, SetUInt64)
#undef ASTROCAL_MAP_KEY
    default:
      return in_.Fail("a map's key of a type the mapping has no key for");
  }
}

bool Reader::Element(pb::Message* m, const pb::Reflection* r, const Field* f, bool add) {
  switch (f->cpp_type()) {
    case Field::CPPTYPE_MESSAGE:
      if (IsWellKnown(f->message_type()))
        return in_.Fail(f->message_type()->full_name() +
                        " is a well-known type, which this reader does not take");
      if (!in_.At('{')) return Expected(f);
      return Object(add ? r->AddMessage(m, f) : r->MutableMessage(m, f));
    case Field::CPPTYPE_STRING: {
      std::string_view s;
      if (!in_.At('"')) return Expected(f);
      if (!in_.String(&s, &value_scratch_)) return false;
      std::string value(s);
      if (f->type() == Field::TYPE_BYTES && !json::DecodeBase64(s, &value))
        return in_.Fail(Quoted(s) + " is not base64 (A-Z a-z 0-9 and + / or - _, padded with = to 4 or not)");
      add ? r->AddString(m, f, std::move(value)) : r->SetString(m, f, std::move(value));
      return true;
    }
    case Field::CPPTYPE_BOOL: {
      const bool v = in_.At('t');
      if (!v && !in_.At('f')) return Expected(f);
      if (!in_.Literal(v ? "true" : "false")) return false;
      add ? r->AddBool(m, f, v) : r->SetBool(m, f, v);
      return true;
    }
    case Field::CPPTYPE_ENUM: {
      int v = 0;
      if (!Enum(f, &v)) return false;
      add ? r->AddEnumValue(m, f, v) : r->SetEnumValue(m, f, v);
      return true;
    }
    default:
      break;
  }
  if (!in_.AtNumber() && !in_.At('"')) return Expected(f);
#define ASTROCAL_NUMBER(CPPTYPE, T, READ, NAME)          \
  case Field::CPPTYPE: {                                 \
    T v{};                                               \
    if (!READ(f, &v)) return false;                      \
    add ? r->Add##NAME(m, f, v) : r->Set##NAME(m, f, v); \
    return true;                                         \
  }
  switch (f->cpp_type()) {
    ASTROCAL_NUMBER(CPPTYPE_INT32, int32_t, Integer, Int32)
    ASTROCAL_NUMBER(CPPTYPE_INT64, int64_t, Integer, Int64)
    ASTROCAL_NUMBER(CPPTYPE_UINT32, uint32_t, Integer, UInt32)
    ASTROCAL_NUMBER(CPPTYPE_UINT64, uint64_t, Integer, UInt64)
    ASTROCAL_NUMBER(CPPTYPE_DOUBLE, double, Floating, Double)
    ASTROCAL_NUMBER(CPPTYPE_FLOAT, float, Floating, Float)
    default:
      return in_.Fail("a field of a type the mapping does not have");
  }
#undef ASTROCAL_NUMBER
}

template <typename T>
bool Reader::Integer(const Field* f, T* out) {
  std::string_view s;
  if (in_.At('"')) return in_.String(&s, &value_scratch_) && IntegerOfString(s, f, out);
  Number n;
  return in_.ReadNumber(&n) && IntegerOf(n, f, out);
}

template <typename T>
bool Reader::IntegerOf(const Number& n, const Field* f, T* out) {
  constexpr T lo = std::numeric_limits<T>::min(), hi = std::numeric_limits<T>::max();
  const bool whole = n.kind != Number::kDouble || n.d == std::trunc(n.d);
  // Protobuf's: an integer literal in range (-0 is 0), or a double that is whole and in range.
  const bool in_range = n.kind == Number::kUnsigned ? std::in_range<T>(n.u)
                        : n.kind == Number::kSigned
                            ? std::in_range<T>(n.i)
                            : n.d >= static_cast<double>(lo) && n.d < static_cast<double>(hi) + 1.0;
  if (!whole) return in_.Fail(fmt::format("{} is not a whole number, as {} is", n.text, f->type_name()));
  if (!in_range)
    return in_.Fail(fmt::format("{} is out of the range of {} ({} to {})", n.text, f->type_name(), lo, hi));
  *out = n.kind == Number::kUnsigned ? static_cast<T>(n.u)
         : n.kind == Number::kSigned ? static_cast<T>(n.i)
                                     : static_cast<T>(n.d);
  return true;
}

template <typename T>
bool Reader::IntegerOfString(std::string_view s, const Field* f, T* out) {
  // Protobuf 3.21's: an optional sign ('+', or '-' for a signed type) and decimal digits, nothing else.
  const bool plus = !s.empty() && s[0] == '+';
  const std::string_view text = s.substr(plus ? 1 : 0);
  const bool minus = std::is_signed_v<T> && !plus && !text.empty() && text[0] == '-';
  const std::string_view digits = text.substr(minus ? 1 : 0);
  if (digits.empty() ||
      !std::all_of(digits.begin(), digits.end(), [](char c) { return c >= '0' && c <= '9'; }))
    return in_.Fail(
        fmt::format("{} is not an integer: {} in a string is its decimal digits", Quoted(s), f->type_name()));
  std::conditional_t<std::is_signed_v<T>, int64_t, uint64_t> v{};
  if (std::from_chars(text.data(), text.data() + text.size(), v).ec != std::errc() || !std::in_range<T>(v))
    return in_.Fail(fmt::format("{} is out of the range of {} ({} to {})", Quoted(s), f->type_name(),
                                std::numeric_limits<T>::min(), std::numeric_limits<T>::max()));
  *out = static_cast<T>(v);
  return true;
}

template <typename T>
bool Reader::Floating(const Field* f, T* out) {
  constexpr bool kFloat = std::is_same_v<T, float>;
  if (in_.At('"')) {
    std::string_view s;
    if (!in_.String(&s, &value_scratch_)) return false;
    double d = 0.0;
    bool integer = false;
    if (s == "NaN" || s == "Infinity" || s == "-Infinity") {
      d = s == "NaN" ? std::numeric_limits<double>::quiet_NaN()
                     : (s[0] == '-' ? -1 : 1) * std::numeric_limits<double>::infinity();
    } else if (s.empty() ||
               json::ScanNumber(s.data(), s.data() + s.size(), &integer) != s.data() + s.size()) {
      return in_.Fail(
          fmt::format("{} is not a number ({} takes a number, or \"NaN\", \"Infinity\", \"-Infinity\")",
                      Quoted(s), f->type_name()));
    } else if (!json::ToDouble(s, &d) || (kFloat && std::fabs(d) > std::numeric_limits<float>::max())) {
      return in_.Fail(fmt::format("{} is beyond the range of a {}", Quoted(s), f->type_name()));
    }
    *out = static_cast<T>(d);
    return true;
  }
  Number n;
  if (!in_.ReadNumber(&n)) return false;
  // Protobuf's conversions: an integer literal straight to T; a double to a float rounded, out of range when
  // that makes it infinite (a string above: when it is beyond the largest float).
  *out = n.kind == Number::kUnsigned ? static_cast<T>(n.u)
         : n.kind == Number::kSigned ? static_cast<T>(n.i)
                                     : static_cast<T>(n.d);
  return !(kFloat && std::isinf(*out)) || in_.Fail(fmt::format("{} is beyond the range of a float", n.text));
}

bool Reader::Enum(const Field* f, int* out) {
  const pb::EnumDescriptor* e = f->enum_type();
  if (in_.At('"')) {
    std::string_view s;
    if (!in_.String(&s, &value_scratch_)) return false;
    const pb::EnumValueDescriptor* v = e->FindValueByName(std::string(s));
    if (v == nullptr)
      return in_.Fail(fmt::format("{} is not a value of {} ({})", Quoted(s), e->full_name(),
                                  Names(e->value_count(), [e](int k) { return e->value(k); })));
    *out = v->number();
    return true;
  }
  if (!in_.AtNumber()) return Expected(f);
  Number n;
  int32_t v = 0;
  if (!in_.ReadNumber(&n) || !IntegerOf(n, f, &v)) return false;
  if (e->file()->syntax() == pb::FileDescriptor::SYNTAX_PROTO2 && e->FindValueByNumber(v) == nullptr)
    return in_.Fail(fmt::format("{} is not a value of {}, a closed enum", v, e->full_name()));
  *out = v;
  return true;
}

void Reader::Reserve(pb::Message* m, const pb::Reflection* r, const Field* f) {
  switch (f->cpp_type()) {  // numbers only: strings, messages and enums grow as they come
    case Field::CPPTYPE_INT32:
      return ReserveAs<int32_t>(m, r, f, in_.CountArrayValues());
    case Field::CPPTYPE_INT64:
      return ReserveAs<int64_t>(m, r, f, in_.CountArrayValues());
    case Field::CPPTYPE_UINT32:
      return ReserveAs<uint32_t>(m, r, f, in_.CountArrayValues());
    case Field::CPPTYPE_UINT64:
      return ReserveAs<uint64_t>(m, r, f, in_.CountArrayValues());
    case Field::CPPTYPE_DOUBLE:
      return ReserveAs<double>(m, r, f, in_.CountArrayValues());
    case Field::CPPTYPE_FLOAT:
      return ReserveAs<float>(m, r, f, in_.CountArrayValues());
    case Field::CPPTYPE_BOOL:
      return ReserveAs<bool>(m, r, f, in_.CountArrayValues());
    default:
      return;
  }
}

}  // namespace

Status ReadProtoJson(std::string_view json, google::protobuf::Message* message,
                     const ProtoJsonOptions& options) {
  message->Clear();
  Reader reader(json, options);
  if (!reader.Document(message)) return InvalidArgument(reader.error()).WithField(reader.error_field());
  return Status::Ok();
}

}  // namespace astrocal::server
