// libFuzzer target: a REST request body → its Protobuf message (server/src/rest_json.h, what every POST route
// parses), then what the server checks at its edge before a session sees it: an OpenSession's header through
// the adapter (units, ranges, cameras), an ingest's epochs against the fuzz unit's cameras and its IMU batch.
// The first byte chooses the route: 0 POST /v1/sessions, 1 …:ingest, 2 …:finish, 3 …:cancel (modulo 4).
// Every refusal must render as the REST error body {"error": {"code", "status", "message", "details"}}, valid
// JSON. And the reader against protobuf 3.21's own JsonStringToMessage (issue 23): a body the server takes,
// which then has no key twice, protobuf takes too and reads to the same message (MessageDifferencer, NaN
// equal to NaN, and the same bytes); so a body protobuf refuses, the server refuses. The empty body is the
// REST layer's own (defaults).
#include <google/protobuf/io/coded_stream.h>
#include <google/protobuf/io/zero_copy_stream_impl_lite.h>
#include <google/protobuf/util/field_comparator.h>
#include <google/protobuf/util/json_util.h>
#include <google/protobuf/util/message_differencer.h>

#include <cstdint>
#include <nlohmann/json.hpp>
#include <string>
#include <string_view>

#include "astrocal/adapter/convert.h"
#include "astrocal/v1/calibration.pb.h"
#include "fuzz_session.h"
#include "rest_json.h"
#include "rest_routes.h"
#include "status_map.h"

namespace {

using namespace astrocal;

void Fail(const std::string& what) {
  fuzz::Fail("fuzz_rest_json", what);
}

// The error body a station would receive for `st`.
void ExpectErrorBody(const Status& st) {
  if (st.ok()) return;
  const nlohmann::json body = nlohmann::json::parse(server::ErrorBody(st), nullptr, false);
  if (body.is_discarded() || !body.contains("error") || !body["error"]["message"].is_string() ||
      body["error"]["status"] != server::GrpcCodeName(st.code()) ||
      body["error"]["code"] != server::HttpStatus(st.code()) || !body["error"]["details"].is_array())
    Fail("the error body of " + st.ToString() +
         " is not {\"error\": {\"code\", \"status\", \"message\", \"details\"}}");
}

std::string DeterministicBytes(const google::protobuf::Message& m) {
  std::string bytes;
  {
    google::protobuf::io::StringOutputStream out(&bytes);
    google::protobuf::io::CodedOutputStream coded(&out);
    coded.SetSerializationDeterministic(true);
    m.SerializeToCodedStream(&coded);
  }
  return bytes;
}

// The body as the server reads it (ParseRequestBody) and as protobuf does: when the server takes it, protobuf
// takes it too, with the same message.
template <typename M>
void ExpectProtobufAgrees(std::string_view body) {
  M ours, theirs;
  if (body.empty() || !server::ParseRequestBody(body, &ours).ok()) return;
  google::protobuf::util::JsonParseOptions options;
  options.ignore_unknown_fields = false;
  const auto st = google::protobuf::util::JsonStringToMessage(
      google::protobuf::StringPiece(body.data(), body.size()), &theirs, options);
  if (!st.ok())
    Fail("a body protobuf refuses (" + std::string(st.message()) + ") was taken: " + Quoted(body, 400));
  google::protobuf::util::DefaultFieldComparator comparator;
  comparator.set_treat_nan_as_equal(true);
  google::protobuf::util::MessageDifferencer differencer;
  differencer.set_field_comparator(&comparator);
  std::string report;
  differencer.ReportDifferencesToString(&report);
  if (!differencer.Compare(theirs, ours))
    Fail("a body was read otherwise than protobuf reads it (" + Quoted(report, 400) +
         "): " + Quoted(body, 400));
  if (DeterministicBytes(theirs) != DeterministicBytes(ours))
    Fail("a body was read to other bytes than protobuf's: " + Quoted(body, 400));
}

// The route of an RPC with a body as the server serves it: its google.api.http annotation (rest_routes.h).
const server::RestRoute& RouteOf(const std::string& rpc) {
  static const std::vector<server::RestRoute> routes = [] {
    auto r = server::AnnotatedRoutes(server::CalibrationServiceDescriptor());
    if (!r.ok()) fuzz::Fail("fuzz_rest_json", "the annotated routes: " + r.status().message());
    return *std::move(r);
  }();
  for (const server::RestRoute& r : routes)
    if (r.rpc->name() == rpc && r.body == "*") return r;
  fuzz::Fail("fuzz_rest_json", "no route with a body for " + rpc);
}

// The body of a session's route as the server reads it: the JSON, then the path's session id bound into it.
template <typename M>
bool ParseForSession(std::string_view body, const std::string& rpc, M* message) {
  Status st = server::ParseRequestBody(body, message);
  if (st.ok()) st = server::BindRequest(RouteOf(rpc), {fuzz::kPathSessionId}, {}, message);
  ExpectErrorBody(st);
  if (st.ok() && message->session_id() != fuzz::kPathSessionId)
    Fail("a body was taken for session " + Quoted(message->session_id()) + ", not the path's");
  return st.ok();
}

void OpenSession(std::string_view body) {
  v1::OpenSessionRequest r;
  const Status st = server::ParseRequestBody(body, &r);
  ExpectErrorBody(st);
  if (!st.ok()) return;
  const Result<DeviceDescription> device = adapter::FromProto(r.header());
  ExpectErrorBody(device.status());
  if (device.ok() && device->cameras.empty()) Fail("a header without cameras was accepted");
}

void Ingest(std::string_view body) {
  v1::IngestRequest r;
  if (!ParseForSession(body, "Ingest", &r)) return;
  const DeviceDescription& device = fuzz::FuzzSession().file.device;
  for (int i = 0; i < r.epochs_size(); ++i) {
    const Result<EpochMeasurement> e =
        adapter::FromProto(r.epochs(i), device, "epochs[" + std::to_string(i) + "]");
    ExpectErrorBody(e.status());
    if (e.ok())
      for (const StarObservation& s : e->stars)
        if (s.camera_index < 0 || s.camera_index >= static_cast<int>(device.cameras.size()))
          Fail("a star of an unknown camera was accepted");
  }
  if (r.has_imu()) {
    const Result<ImuBlock> block = adapter::FromProto(r.imu());
    ExpectErrorBody(block.status());
    if (block.ok() && block->rho_rad.size() * 3 != static_cast<size_t>(r.imu().rho_rad_size()))
      Fail("an IMU batch lost samples");
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size == 0) return 0;
  const std::string_view body(reinterpret_cast<const char*>(data) + 1, size - 1);
  switch (data[0] % 4) {
    case 0:
      ExpectProtobufAgrees<v1::OpenSessionRequest>(body);
      OpenSession(body);
      break;
    case 1:
      ExpectProtobufAgrees<v1::IngestRequest>(body);
      Ingest(body);
      break;
    case 2: {
      ExpectProtobufAgrees<v1::FinishSessionRequest>(body);
      v1::FinishSessionRequest r;
      ParseForSession(body, "FinishSession", &r);
      break;
    }
    default: {
      ExpectProtobufAgrees<v1::CancelSessionRequest>(body);
      v1::CancelSessionRequest r;
      ParseForSession(body, "CancelSession", &r);
      break;
    }
  }
  return 0;
}
