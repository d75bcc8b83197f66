// libFuzzer target: a REST request body → its Protobuf message (server/src/rest_json.h, what every POST route
// parses), then what the server checks at its edge before a session sees it: an OpenSession's header through
// the adapter (units, ranges, cameras), an ingest's epochs against the fuzz unit's cameras and its IMU batch.
// The first byte chooses the route: 0 POST /v1/sessions, 1 …:ingest, 2 …:finish, 3 …:cancel (modulo 4).
// Every refusal must render as the REST error body {"error": {"code", "message"}}, valid JSON.
#include <cstdint>
#include <nlohmann/json.hpp>
#include <string>
#include <string_view>

#include "astrocal/adapter/convert.h"
#include "astrocal/v1/calibration.pb.h"
#include "fuzz_session.h"
#include "rest_json.h"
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
      body["error"]["code"] != server::GrpcCodeName(st.code()))
    Fail("the error body of " + st.ToString() + " is not {\"error\": {\"code\", \"message\"}}");
}

template <typename M>
bool ParseForSession(std::string_view body, M* message) {
  const Status st = server::ParseSessionRequestBody(body, fuzz::kPathSessionId, message);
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
  if (!ParseForSession(body, &r)) return;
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
      OpenSession(body);
      break;
    case 1:
      Ingest(body);
      break;
    case 2: {
      v1::FinishSessionRequest r;
      ParseForSession(body, &r);
      break;
    }
    default: {
      v1::CancelSessionRequest r;
      ParseForSession(body, &r);
      break;
    }
  }
  return 0;
}
