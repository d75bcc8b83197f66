// The JSON text under the proto3 JSON reader (proto_json.h, issue 23): a cursor over RFC 8259 JSON that reads
// one token at a time where it stands, the path of the value it is in ($.epochs[3].stars[0].b[1]) and the
// first error, said with that path. Nothing here allocates but a string with escapes, decoded.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>
#include <vector>

namespace astrocal::server::json {

// A JSON number as protobuf 3.21 reads one: an integer literal (no fraction, no exponent) that fits 64 bits
// as that integer (so -0 is the integer 0, also for a double field), anything else as the nearest double.
struct Number {
  enum Kind { kUnsigned, kSigned, kDouble } kind = kDouble;
  uint64_t u = 0;
  int64_t i = 0;
  double d = 0.0;
  std::string_view text;
};

// One step of the path to a value: a field (its key as written), an array's element, or a map's key.
struct Step {
  std::string_view name;
  int64_t index = -1;
  bool map_key = false;
};

// The end of the JSON number at p (-?(0|[1-9][0-9]*)(\.[0-9]+)?([eE][+-]?[0-9]+)?), or nullptr when none
// begins there; *integer: it has neither fraction nor exponent.
const char* ScanNumber(const char* p, const char* end, bool* integer);

// The nearest double to a JSON number's text (as strtod: below a double's range ±0); false beyond the range.
bool ToDouble(std::string_view text, double* d);

// Protobuf 3.21's base64 for bytes: the standard or the URL-safe alphabet (not both in one), padded to a
// multiple of 4 or not padded, the bits after the last byte zero.
bool DecodeBase64(std::string_view in, std::string* out);

class Cursor {
 public:
  explicit Cursor(std::string_view text)
      : begin_(text.data()), p_(text.data()), end_(text.data() + text.size()) {}

  bool AtEnd() const { return p_ == end_; }
  bool At(char c) const { return p_ < end_ && *p_ == c; }
  bool AtNumber() const { return p_ < end_ && (*p_ == '-' || (*p_ >= '0' && *p_ <= '9')); }
  void Skip() { ++p_; }  // past the structural character At() saw
  void Space() {
    while (p_ < end_ && (*p_ == ' ' || *p_ == '\t' || *p_ == '\n' || *p_ == '\r')) ++p_;
  }
  // Past the '[' or '{' At() saw and the space after it; *more: a value follows (else past `close` too).
  void Open(char close, bool* more);
  // After a value in an array or an object: past ',' and space (*more), or past `close` (not *more); a
  // syntax error when neither comes, or ',' comes before `close`.
  bool Next(char close, bool* more);

  bool Literal(std::string_view word);                        // true, false, null
  bool String(std::string_view* view, std::string* scratch);  // at '"': in the text, or decoded in *scratch
  bool ReadNumber(Number* n);
  // The values that begin at the array's own depth, for the array at '[' (commas alone count none); only an
  // estimate for a malformed array, whose parse then fails.
  size_t CountArrayValues() const;

  std::string Found() const;  // the text where the cursor is, quoted, or "the end of the body"
  std::string Kind() const;   // the kind of value that begins there ("a string", "null", …)

  std::vector<Step>& steps() { return steps_; }
  std::string Path() const;
  bool Fail(std::string_view what);    // "PATH: what", the first error only; false
  bool Syntax(std::string_view what);  // the same with "(byte N)"
  bool FailWith(std::string message);  // a message that says where in its own words
  // Fail for a key of the object here that is wrong itself (not a field): its error_field is the key's.
  bool FailAtKey(std::string_view key, std::string_view what);
  const std::string& error() const { return error_; }
  // Where the first error was, as a field path of the request ("epochs[3].stars[0].b",
  // google.rpc.BadRequest's form: the path without its "$."); "" for the body as a whole.
  const std::string& error_field() const { return error_field_; }

 private:
  const char* const begin_;
  const char* p_;
  const char* const end_;
  std::vector<Step> steps_;
  std::string error_;
  std::string error_field_;
};

}  // namespace astrocal::server::json
