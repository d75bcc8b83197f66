#include "json_cursor.h"

#include <fmt/format.h>

#include <algorithm>
#include <charconv>
#include <cstring>

#include "astrocal/core/status.h"

namespace astrocal::server::json {
namespace {

bool IsDigit(char c) {
  return c >= '0' && c <= '9';
}
bool IsSpace(char c) {
  return c == ' ' || c == '\t' || c == '\n' || c == '\r';
}

// \uXXXX's four digits at p, past them.
bool Hex4(const char*& p, const char* end, uint32_t* v) {
  if (end - p < 4) return false;
  uint32_t x = 0;
  for (int k = 0; k < 4; ++k, ++p) {
    const int c = *p | 0x20;  // a letter in lower case
    const int d = IsDigit(*p) ? *p - '0' : c >= 'a' && c <= 'f' ? c - 'a' + 10 : -1;
    if (d < 0) return false;
    x = x * 16 + static_cast<uint32_t>(d);
  }
  *v = x;
  return true;
}

void AppendUtf8(uint32_t cp, std::string* out) {
  const auto byte = [](uint32_t v) { return static_cast<char>(v); };
  if (cp < 0x80) {
    out->push_back(byte(cp));
  } else if (cp < 0x800) {
    out->append({byte(0xc0 | (cp >> 6)), byte(0x80 | (cp & 0x3f))});
  } else if (cp < 0x10000) {
    out->append({byte(0xe0 | (cp >> 12)), byte(0x80 | ((cp >> 6) & 0x3f)), byte(0x80 | (cp & 0x3f))});
  } else {
    out->append({byte(0xf0 | (cp >> 18)), byte(0x80 | ((cp >> 12) & 0x3f)), byte(0x80 | ((cp >> 6) & 0x3f)),
                 byte(0x80 | (cp & 0x3f))});
  }
}

}  // namespace

const char* ScanNumber(const char* p, const char* end, bool* integer) {
  if (p < end && *p == '-') ++p;
  if (p == end || !IsDigit(*p)) return nullptr;
  if (*p == '0') {
    if (++p < end && IsDigit(*p)) return nullptr;  // a leading zero
  } else {
    while (p < end && IsDigit(*p)) ++p;
  }
  *integer = true;
  if (p < end && *p == '.') {
    if (++p == end || !IsDigit(*p)) return nullptr;
    while (p < end && IsDigit(*p)) ++p;
    *integer = false;
  }
  if (p < end && (*p == 'e' || *p == 'E')) {
    if (++p < end && (*p == '+' || *p == '-')) ++p;
    if (p == end || !IsDigit(*p)) return nullptr;
    while (p < end && IsDigit(*p)) ++p;
    *integer = false;
  }
  return p;
}

bool ToDouble(std::string_view text, double* d) {
  const auto [end, ec] = std::from_chars(text.data(), text.data() + text.size(), *d);
  if (ec == std::errc()) return end == text.data() + text.size();
  if (ec != std::errc::result_out_of_range) return false;
  // from_chars calls both ends out of range: the power of ten of the first significant digit tells them
  // apart.
  size_t k = text[0] == '-' ? 1 : 0;
  long magnitude = -1;
  for (; k < text.size() && IsDigit(text[k]); ++k) magnitude += text[k] != '0' || magnitude >= 0 ? 1 : 0;
  if (magnitude < 0 && k < text.size() && text[k] == '.')
    for (++k; k < text.size() && text[k] == '0'; ++k) --magnitude;
  while (k < text.size() && text[k] != 'e' && text[k] != 'E') ++k;
  const bool negative_exponent = k + 1 < text.size() && text[k + 1] == '-';
  long exponent = 0;
  for (++k; k < text.size(); ++k)
    if (IsDigit(text[k]) && exponent < 100000) exponent = exponent * 10 + (text[k] - '0');
  if (magnitude + (negative_exponent ? -exponent : exponent) >= 0) return false;
  *d = text[0] == '-' ? -0.0 : 0.0;
  return true;
}

bool DecodeBase64(std::string_view in, std::string* out) {
  size_t n = in.size();
  if (n % 4 == 0 && n > 0 && in[n - 1] == '=') n -= in[n - 2] == '=' ? 2 : 1;
  if (n % 4 == 1) return false;
  int alphabet = 0;  // 1: + and /, 2: - and _
  uint32_t bits = 0;
  int count = 0;
  out->clear();
  for (size_t k = 0; k < n; ++k) {
    const char c = in[k];
    uint32_t v = 0;
    if (c >= 'A' && c <= 'Z') {
      v = static_cast<uint32_t>(c - 'A');
    } else if (c >= 'a' && c <= 'z') {
      v = static_cast<uint32_t>(c - 'a' + 26);
    } else if (IsDigit(c)) {
      v = static_cast<uint32_t>(c - '0' + 52);
    } else if ((c == '+' || c == '/') && alphabet != 2) {
      alphabet = 1;
      v = c == '+' ? 62 : 63;
    } else if ((c == '-' || c == '_') && alphabet != 1) {
      alphabet = 2;
      v = c == '-' ? 62 : 63;
    } else {
      return false;
    }
    bits = (bits << 6) | v;
    if ((count += 6) >= 8) {
      count -= 8;
      out->push_back(static_cast<char>((bits >> count) & 0xffu));
      bits &= (1u << count) - 1;
    }
  }
  return bits == 0;
}

void Cursor::Open(char close, bool* more) {
  ++p_;
  Space();
  *more = !At(close);
  if (!*more) ++p_;
}

bool Cursor::Next(char close, bool* more) {
  Space();
  *more = At(',');
  if (!*more && !At(close))
    return Syntax(fmt::format("expected ',' or '{}' after a value, found {}", close, Found()));
  ++p_;
  if (!*more) return true;
  Space();
  return !At(close) || Syntax(fmt::format("a ',' before '{}': JSON has no trailing comma", close));
}

bool Cursor::Literal(std::string_view word) {
  if (static_cast<size_t>(end_ - p_) < word.size() || std::memcmp(p_, word.data(), word.size()) != 0)
    return Syntax(fmt::format("expected {}, found {}", word, Found()));
  p_ += word.size();
  return true;
}

bool Cursor::String(std::string_view* view, std::string* scratch) {
  const char* start = ++p_;
  while (p_ < end_ && *p_ != '"' && *p_ != '\\' && static_cast<unsigned char>(*p_) >= 0x20) ++p_;
  if (At('"')) {
    *view = std::string_view(start, static_cast<size_t>(p_++ - start));
    return true;
  }
  scratch->assign(start, p_);
  while (p_ < end_ && *p_ != '"') {
    const unsigned char c = static_cast<unsigned char>(*p_);
    if (c < 0x20)
      return Syntax(
          fmt::format("a control character (U+{:04X}) in a string: JSON escapes it (\\u{:04x})", c, c));
    if (c != '\\') {
      scratch->push_back(*p_++);
      continue;
    }
    if (end_ - p_ < 2) break;
    const char e = p_[1];
    p_ += 2;
    static constexpr std::string_view kFrom = "\"\\/bfnrt", kTo = "\"\\/\b\f\n\r\t";
    if (const size_t k = kFrom.find(e); k != std::string_view::npos) {
      scratch->push_back(kTo[k]);
      continue;
    }
    if (e != 'u')
      return Syntax(
          fmt::format("the escape \\{} is not JSON's (\\\" \\\\ \\/ \\b \\f \\n \\r \\t \\uXXXX)",
                      e > 0x20 && e < 0x7f ? std::string(1, e) : Quoted(std::string_view(&e, 1), 1)));
    uint32_t cp = 0, low = 0;
    if (!Hex4(p_, end_, &cp)) return Syntax("\\u is not followed by 4 hexadecimal digits");
    const bool high = cp >= 0xd800 && cp <= 0xdbff;
    if ((cp >= 0xdc00 && cp <= 0xdfff) ||
        (high && (end_ - p_ < 2 || p_[0] != '\\' || p_[1] != 'u' || (p_ += 2, !Hex4(p_, end_, &low)) ||
                  low < 0xdc00 || low > 0xdfff)))
      return Syntax(fmt::format("\\u{:04x} is half of a UTF-16 surrogate pair, alone", cp));
    AppendUtf8(high ? 0x10000 + ((cp - 0xd800) << 10) + (low - 0xdc00) : cp, scratch);
  }
  if (!At('"')) return Syntax("the body ends inside a string");
  ++p_;
  *view = *scratch;
  return true;
}

bool Cursor::ReadNumber(Number* n) {
  bool integer = false;
  const char* end = ScanNumber(p_, end_, &integer);
  if (end == nullptr) {
    const char* q = p_;
    while (q < end_ && q - p_ < 24 && !IsSpace(*q) && std::strchr(",:]}", *q) == nullptr) ++q;
    return Syntax(fmt::format("{} is not a JSON number (-?digits[.digits][e±digits], no leading zero)",
                              Quoted(std::string_view(p_, static_cast<size_t>(q - p_)), 24)));
  }
  n->text = std::string_view(p_, static_cast<size_t>(end - p_));
  p_ = end;
  const char* first = n->text.data();
  if (integer && *first == '-' && std::from_chars(first, end, n->i).ec == std::errc()) {
    n->kind = Number::kSigned;
  } else if (integer && *first != '-' && std::from_chars(first, end, n->u).ec == std::errc()) {
    n->kind = Number::kUnsigned;
  } else {
    n->kind = Number::kDouble;
    if (!ToDouble(n->text, &n->d)) return Fail(fmt::format("{} is beyond the range of a double", n->text));
  }
  return true;
}

size_t Cursor::CountArrayValues() const {
  const size_t size = static_cast<size_t>(end_ - p_);
  size_t count = 0;
  int depth = 0;
  bool expect_value = true;
  for (size_t k = 1; k < size && depth >= 0; ++k) {
    const char c = p_[k];
    if (IsSpace(c)) continue;
    if (depth == 0 && expect_value && c != ',' && c != ']') ++count;
    expect_value = depth == 0 && c == ',';
    if (c == '[' || c == '{') ++depth;
    if (c == ']' || c == '}') --depth;
    if (c == '"')
      for (++k; k < size && p_[k] != '"'; ++k) k += p_[k] == '\\' ? 1 : 0;
  }
  return count;
}

std::string Cursor::Found() const {
  if (p_ == end_) return "the end of the body";
  return Quoted(std::string_view(p_, std::min<size_t>(12, static_cast<size_t>(end_ - p_))), 12);
}

std::string Cursor::Kind() const {
  if (p_ == end_) return "the end of the body";
  static constexpr std::string_view kStarts = "{[\"tfn";
  static constexpr const char* kKinds[] = {"an object", "an array", "a string", "true", "false", "null"};
  if (const size_t k = kStarts.find(*p_); k != std::string_view::npos) return kKinds[k];
  return AtNumber() ? "a number" : Found();
}

std::string Cursor::Path() const {
  std::string path = "$";
  for (const Step& s : steps_) {
    if (s.map_key)
      path += fmt::format("[{}]", Quoted(s.name));
    else if (s.index >= 0)
      path += fmt::format("[{}]", s.index);
    else
      path += fmt::format(".{}", s.name);
  }
  return path;
}

bool Cursor::Fail(std::string_view what) {
  return FailWith(fmt::format("{}: {}", Path(), what));
}

bool Cursor::FailAtKey(std::string_view key, std::string_view what) {
  if (!error_.empty()) return false;
  Fail(what);
  error_field_ +=
      (error_field_.empty() ? "" : ".") + std::string(key.substr(0, 128));  // a client's key: bounded
  return false;
}

bool Cursor::Syntax(std::string_view what) {
  return Fail(fmt::format("{} (byte {})", what, p_ - begin_));
}

bool Cursor::FailWith(std::string message) {
  if (!error_.empty()) return false;
  error_ = std::move(message);
  const std::string path = Path();
  error_field_ = path.substr(path.rfind("$.", 0) == 0 ? 2 : 1);
  return false;
}

}  // namespace astrocal::server::json
