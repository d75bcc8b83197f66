#include "astrocal/adapter/document_json.h"

#include <fmt/format.h>

#include <charconv>
#include <cmath>
#include <limits>

namespace astrocal::adapter {

namespace {

using google::protobuf::FieldDescriptor;
using google::protobuf::Message;
using google::protobuf::Reflection;
using json = nlohmann::ordered_json;

const v1::Rendering& RenderingOf(const FieldDescriptor* f) {
  return f->options().GetExtension(v1::rendering);
}

// The numbers a shape groups, and how many of them a group has: 9 for "3x3" (one matrix), 9 and 3 for the
// lists. 0: no shape.
struct Shape {
  int group = 0;  // numbers per matrix or vector
  bool list = false;
  bool matrix = false;
};
Shape ShapeOf(const v1::Rendering& r) {
  if (r.shape() == "3x3") return {9, false, true};
  if (r.shape() == "3x3 list") return {9, true, true};
  if (r.shape() == "3 list") return {3, true, false};
  return {};
}

json Number(double x, bool zero_is_null) {
  if (!std::isfinite(x) || (zero_is_null && x == 0.0)) return nullptr;
  return x;
}

json Matrix(const double* m) {
  return json::array(
      {json::array({m[0], m[1], m[2]}), json::array({m[3], m[4], m[5]}), json::array({m[6], m[7], m[8]})});
}

json RepeatedDoubles(const Message& m, const FieldDescriptor* f, const v1::Rendering& r) {
  const Reflection* re = m.GetReflection();
  const int n = re->FieldSize(m, f);
  std::vector<double> v(static_cast<size_t>(n));
  for (int i = 0; i < n; ++i) v[static_cast<size_t>(i)] = re->GetRepeatedDouble(m, f, i);
  const Shape shape = ShapeOf(r);
  if (shape.group > 0 && !shape.list && n == 0) return nullptr;  // a matrix that is not there
  json out = json::array();
  if (shape.group > 0 && (shape.list ? n % shape.group == 0 : n == shape.group)) {
    for (int i = 0; i < n; i += shape.group) {
      json one = shape.matrix ? Matrix(&v[static_cast<size_t>(i)])
                              : json::array({Number(v[static_cast<size_t>(i)], false),
                                             Number(v[static_cast<size_t>(i) + 1], false),
                                             Number(v[static_cast<size_t>(i) + 2], false)});
      if (!shape.list) return one;
      out.push_back(std::move(one));
    }
    return out;
  }
  for (double x : v) out.push_back(Number(x, r.zero_is_null()));  // a wrong count stays visible, flat
  return out;
}

json Scalar(const Message& m, const FieldDescriptor* f, int index, const v1::Rendering& r) {
  const Reflection* re = m.GetReflection();
  const bool rep = index >= 0;
  switch (f->cpp_type()) {
    case FieldDescriptor::CPPTYPE_DOUBLE:
      return Number(rep ? re->GetRepeatedDouble(m, f, index) : re->GetDouble(m, f), r.zero_is_null());
    case FieldDescriptor::CPPTYPE_FLOAT:
      return Number(rep ? re->GetRepeatedFloat(m, f, index) : re->GetFloat(m, f), r.zero_is_null());
    case FieldDescriptor::CPPTYPE_INT32:
      return rep ? re->GetRepeatedInt32(m, f, index) : re->GetInt32(m, f);
    case FieldDescriptor::CPPTYPE_UINT32:
      return rep ? re->GetRepeatedUInt32(m, f, index) : re->GetUInt32(m, f);
    case FieldDescriptor::CPPTYPE_INT64: {
      const int64_t v = rep ? re->GetRepeatedInt64(m, f, index) : re->GetInt64(m, f);
      return r.int64_number() ? json(v) : json(std::to_string(v));
    }
    case FieldDescriptor::CPPTYPE_UINT64: {
      const uint64_t v = rep ? re->GetRepeatedUInt64(m, f, index) : re->GetUInt64(m, f);
      return r.int64_number() ? json(v) : json(std::to_string(v));
    }
    case FieldDescriptor::CPPTYPE_BOOL:
      return rep ? re->GetRepeatedBool(m, f, index) : re->GetBool(m, f);
    case FieldDescriptor::CPPTYPE_ENUM: {
      const int v = rep ? re->GetRepeatedEnumValue(m, f, index) : re->GetEnumValue(m, f);
      const auto* value = f->enum_type()->FindValueByNumber(v);
      return value != nullptr ? json(value->name()) : json(v);
    }
    case FieldDescriptor::CPPTYPE_STRING:
      return rep ? re->GetRepeatedString(m, f, index) : re->GetString(m, f);
    case FieldDescriptor::CPPTYPE_MESSAGE:
      return RenderDocument(rep ? re->GetRepeatedMessage(m, f, index) : re->GetMessage(m, f));
  }
  return nullptr;
}

// A scalar at its proto3 default (what ABSENT_OMIT leaves out).
bool AtDefault(const Message& m, const FieldDescriptor* f) {
  const Reflection* re = m.GetReflection();
  switch (f->cpp_type()) {
    case FieldDescriptor::CPPTYPE_DOUBLE:
      return re->GetDouble(m, f) == 0.0;
    case FieldDescriptor::CPPTYPE_FLOAT:
      return re->GetFloat(m, f) == 0.0f;
    case FieldDescriptor::CPPTYPE_INT32:
      return re->GetInt32(m, f) == 0;
    case FieldDescriptor::CPPTYPE_UINT32:
      return re->GetUInt32(m, f) == 0;
    case FieldDescriptor::CPPTYPE_INT64:
      return re->GetInt64(m, f) == 0;
    case FieldDescriptor::CPPTYPE_UINT64:
      return re->GetUInt64(m, f) == 0;
    case FieldDescriptor::CPPTYPE_BOOL:
      return !re->GetBool(m, f);
    case FieldDescriptor::CPPTYPE_ENUM:
      return re->GetEnumValue(m, f) == 0;
    case FieldDescriptor::CPPTYPE_STRING:
      return re->GetString(m, f).empty();
    case FieldDescriptor::CPPTYPE_MESSAGE:
      return !re->HasField(m, f);
  }
  return false;
}

// ---- reading ----

struct Reader {
  const DocumentReadOptions& options;

  Status Fail(const std::string& path, const std::string& what) const {
    return Status(StatusCode::kInvalidArgument, fmt::format("{}: {}", path, what))
        .WithField(path.size() > 2 ? path.substr(2) : std::string());  // without "$."
  }

  template <typename T>
  Status Integer(const nlohmann::json& v, const std::string& path, T* out) const {
    if (v.is_number_integer()) {
      if (v.is_number_unsigned() ? v.get<uint64_t>() > static_cast<uint64_t>(std::numeric_limits<T>::max())
                                 : (v.get<int64_t>() < static_cast<int64_t>(std::numeric_limits<T>::min()) ||
                                    (std::is_signed_v<T> &&
                                     v.get<int64_t>() > static_cast<int64_t>(std::numeric_limits<T>::max()))))
        return Fail(path, "the number is out of range");
      *out = v.get<T>();
      return Status::Ok();
    }
    if (v.is_number_float()) {
      const double d = v.get<double>();
      if (std::floor(d) != d || std::fabs(d) > 9.007199254740992e15) return Fail(path, "not a whole number");
      if (d < static_cast<double>(std::numeric_limits<T>::min()) ||
          d > static_cast<double>(std::numeric_limits<T>::max()))
        return Fail(path, "the number is out of range");
      *out = static_cast<T>(d);
      return Status::Ok();
    }
    if (v.is_string()) {
      const std::string& s = v.get_ref<const std::string&>();
      T x{};
      const auto [end, ec] = std::from_chars(s.data(), s.data() + s.size(), x);
      if (ec != std::errc() || end != s.data() + s.size() || s.empty())
        return Fail(path, fmt::format("{:?} is not a whole number in range", s.substr(0, 40)));
      *out = x;
      return Status::Ok();
    }
    return Fail(path, "a whole number is expected");
  }

  Status Double(const nlohmann::json& v, const std::string& path, const v1::Rendering& r, double* out) const {
    if (v.is_null()) {
      *out = r.zero_is_null() ? 0.0 : std::numeric_limits<double>::quiet_NaN();
      return Status::Ok();
    }
    if (v.is_string()) {  // the proto3 JSON mapping's words (a history stored by an earlier server)
      const std::string& word = v.get_ref<const std::string&>();
      const double inf = std::numeric_limits<double>::infinity();
      if (word == "NaN" || word == "Infinity" || word == "-Infinity") {
        *out = word == "NaN" ? std::numeric_limits<double>::quiet_NaN() : word == "Infinity" ? inf : -inf;
        return Status::Ok();
      }
    }
    if (!v.is_number()) return Fail(path, "a number is expected");
    *out = v.get<double>();
    return Status::Ok();
  }

  // A whole number of type T into the field (added when it is repeated, else set).
  template <typename T>
  Status Whole(const nlohmann::json& v, const std::string& path, Message* m, const FieldDescriptor* f,
               void (Reflection::*add)(Message*, const FieldDescriptor*, T) const,
               void (Reflection::*set)(Message*, const FieldDescriptor*, T) const) const {
    T x{};
    if (Status s = Integer(v, path, &x); !s.ok()) return s;
    (m->GetReflection()->*(f->is_repeated() ? add : set))(m, f, x);
    return Status::Ok();
  }

  // One value into the field: added to a repeated one, else set.
  Status Value(const nlohmann::json& v, const std::string& path, Message* m, const FieldDescriptor* f) const {
    const Reflection* re = m->GetReflection();
    const v1::Rendering& r = RenderingOf(f);
    const bool rep = f->is_repeated();
    switch (f->cpp_type()) {
      case FieldDescriptor::CPPTYPE_DOUBLE:
      case FieldDescriptor::CPPTYPE_FLOAT: {
        double x = 0;
        if (Status s = Double(v, path, r, &x); !s.ok()) return s;
        if (f->cpp_type() == FieldDescriptor::CPPTYPE_FLOAT)
          rep ? re->AddFloat(m, f, static_cast<float>(x)) : re->SetFloat(m, f, static_cast<float>(x));
        else
          rep ? re->AddDouble(m, f, x) : re->SetDouble(m, f, x);
        return Status::Ok();
      }
      case FieldDescriptor::CPPTYPE_INT32:
        return Whole<int32_t>(v, path, m, f, &Reflection::AddInt32, &Reflection::SetInt32);
      case FieldDescriptor::CPPTYPE_UINT32:
        return Whole<uint32_t>(v, path, m, f, &Reflection::AddUInt32, &Reflection::SetUInt32);
      case FieldDescriptor::CPPTYPE_INT64:
        return Whole<int64_t>(v, path, m, f, &Reflection::AddInt64, &Reflection::SetInt64);
      case FieldDescriptor::CPPTYPE_UINT64:
        return Whole<uint64_t>(v, path, m, f, &Reflection::AddUInt64, &Reflection::SetUInt64);
      case FieldDescriptor::CPPTYPE_BOOL:
        if (!v.is_boolean()) return Fail(path, "true or false is expected");
        rep ? re->AddBool(m, f, v.get<bool>()) : re->SetBool(m, f, v.get<bool>());
        return Status::Ok();
      case FieldDescriptor::CPPTYPE_ENUM: {
        int number = 0;
        if (v.is_string()) {
          const auto* value = f->enum_type()->FindValueByName(v.get<std::string>());
          if (value == nullptr)
            return Fail(path, fmt::format("{:?} is not a {}", v.get<std::string>().substr(0, 40),
                                          f->enum_type()->full_name()));
          number = value->number();
        } else if (Status s = Integer(v, path, &number); !s.ok()) {
          return s;
        }
        rep ? re->AddEnumValue(m, f, number) : re->SetEnumValue(m, f, number);
        return Status::Ok();
      }
      case FieldDescriptor::CPPTYPE_STRING:
        if (!v.is_string()) return Fail(path, "a string is expected");
        rep ? re->AddString(m, f, v.get<std::string>()) : re->SetString(m, f, v.get<std::string>());
        return Status::Ok();
      case FieldDescriptor::CPPTYPE_MESSAGE:
        return Object(v, path, rep ? re->AddMessage(m, f) : re->MutableMessage(m, f));
    }
    return Fail(path, "a field of an unknown kind");
  }

  // A shaped repeated double: one matrix, or a list of matrices or vectors, back to its numbers.
  Status Shaped(const nlohmann::json& v, const std::string& path, Message* m, const FieldDescriptor* f,
                const Shape& shape) const {
    const auto group = [&](const nlohmann::json& g, const std::string& where) -> Status {
      const int rows = shape.matrix ? 3 : 1;
      if (shape.matrix && (!g.is_array() || g.size() != 3))
        return Fail(where, "a 3×3 matrix (3 rows) is expected");
      for (int i = 0; i < rows; ++i) {
        const nlohmann::json& row = shape.matrix ? g[static_cast<size_t>(i)] : g;
        const std::string at = shape.matrix ? fmt::format("{}[{}]", where, i) : where;
        if (!row.is_array() || row.size() != 3) return Fail(at, "3 numbers are expected");
        for (size_t k = 0; k < 3; ++k)
          if (Status s = Value(row[k], fmt::format("{}[{}]", at, k), m, f); !s.ok()) return s;
      }
      return Status::Ok();
    };
    if (!v.is_array()) return Fail(path, "an array is expected");
    if (shape.list && !v.empty() && !v[0].is_array()) {  // a wrong count, rendered flat
      for (size_t i = 0; i < v.size(); ++i)
        if (Status s = Value(v[i], fmt::format("{}[{}]", path, i), m, f); !s.ok()) return s;
      return Status::Ok();
    }
    if (!shape.list) {
      // A flat array of 9 (a document older than the shapes, or a wrong count the renderer left flat).
      if (v.size() != 3 || !v[0].is_array()) {
        for (size_t i = 0; i < v.size(); ++i)
          if (Status s = Value(v[i], fmt::format("{}[{}]", path, i), m, f); !s.ok()) return s;
        return Status::Ok();
      }
      return group(v, path);
    }
    for (size_t i = 0; i < v.size(); ++i)
      if (Status s = group(v[i], fmt::format("{}[{}]", path, i)); !s.ok()) return s;
    return Status::Ok();
  }

  Status Object(const nlohmann::json& j, const std::string& path, Message* m) const {
    if (!j.is_object()) return Fail(path, "an object is expected");
    const auto* d = m->GetDescriptor();
    for (const auto& [key, v] : j.items()) {
      const std::string at = path + "." + key;
      const FieldDescriptor* f = d->FindFieldByName(key);
      for (int i = 0; f == nullptr && i < d->field_count(); ++i)
        if (d->field(i)->json_name() == key) f = d->field(i);
      if (f == nullptr || RenderingOf(f).hidden()) {
        if (options.skip_unknown_keys) {
          if (options.skipped != nullptr)
            *options.skipped += (options.skipped->empty() ? "" : ", ") + at.substr(2);
          continue;
        }
        return Fail(at, fmt::format("{} has no key {:?}", d->name(), key));
      }
      if (v.is_null() && (f->is_repeated() || f->cpp_type() == FieldDescriptor::CPPTYPE_MESSAGE)) {
        m->GetReflection()->ClearField(m, f);
        continue;
      }
      if (!f->is_repeated()) {
        if (Status s = Value(v, at, m, f); !s.ok()) return s;
        continue;
      }
      const Shape shape = ShapeOf(RenderingOf(f));
      if (shape.group > 0 && f->cpp_type() == FieldDescriptor::CPPTYPE_DOUBLE) {
        if (Status s = Shaped(v, at, m, f, shape); !s.ok()) return s;
        continue;
      }
      if (!v.is_array()) return Fail(at, "an array is expected");
      for (size_t i = 0; i < v.size(); ++i)
        if (Status s = Value(v[i], fmt::format("{}[{}]", at, i), m, f); !s.ok()) return s;
    }
    return Status::Ok();
  }
};

}  // namespace

nlohmann::ordered_json RenderDocument(const Message& m) {
  const auto* d = m.GetDescriptor();
  const Reflection* re = m.GetReflection();
  json out = json::object();
  for (int i = 0; i < d->field_count(); ++i) {
    const FieldDescriptor* f = d->field(i);
    const v1::Rendering& r = RenderingOf(f);
    if (r.hidden()) continue;
    const bool omit = r.absent() == v1::Rendering::ABSENT_OMIT;
    if (f->is_repeated()) {
      const int n = re->FieldSize(m, f);
      if (n == 0 && omit) continue;
      if (n == 0 && r.absent() == v1::Rendering::ABSENT_NULL) {
        out[f->name()] = nullptr;
        continue;
      }
      if (f->cpp_type() == FieldDescriptor::CPPTYPE_DOUBLE) {
        out[f->name()] = RepeatedDoubles(m, f, r);
        continue;
      }
      json list = json::array();
      for (int k = 0; k < n; ++k) list.push_back(Scalar(m, f, k, r));
      out[f->name()] = std::move(list);
      continue;
    }
    if (f->cpp_type() == FieldDescriptor::CPPTYPE_MESSAGE && !re->HasField(m, f)) {
      if (!omit) out[f->name()] = nullptr;
      continue;
    }
    if (f->has_presence() && !re->HasField(m, f)) continue;  // a proto3 optional that is not set
    if (omit && AtDefault(m, f)) continue;
    out[f->name()] = Scalar(m, f, -1, r);
  }
  return out;
}

std::string DocumentJson(const Message& m, int indent) {
  return RenderDocument(m).dump(indent, ' ', false, json::error_handler_t::replace);
}

Status ReadDocument(const nlohmann::json& document, Message* message, const DocumentReadOptions& options) {
  message->Clear();
  return Reader{options}.Object(document, "$", message);
}

Status ReadDocument(std::string_view text, Message* message, const DocumentReadOptions& options) {
  const nlohmann::json j = nlohmann::json::parse(text, nullptr, false);
  if (j.is_discarded()) return Status(StatusCode::kInvalidArgument, "the document is not JSON");
  return ReadDocument(j, message, options);
}

}  // namespace astrocal::adapter
