// Writes the seed corpora of the fuzz targets (tests/fuzz/corpus/<target>/seed-*) from the fuzz unit's
// session (fuzz_session.h). Run once when the fuzz unit or a target's input format changes:
//   cmake --build --preset fuzz --target fuzz_make_corpus && build/fuzz/tests/fuzz/fuzz_make_corpus
//   tests/fuzz/corpus
// The regression inputs beside the seeds (named after their bug) are the fuzzers' findings, kept by hand.
#include <google/protobuf/util/json_util.h>

#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "astrocal/adapter/packets.h"
#include "astrocal/format/session_file.h"
#include "fuzz_session.h"

namespace {

using namespace astrocal;
namespace fs = std::filesystem;

void Write(const fs::path& dir, const std::string& name, const std::string& bytes) {
  fs::create_directories(dir);
  std::ofstream(dir / name, std::ios::binary) << bytes;
  std::printf("%s (%zu bytes)\n", (dir / name).c_str(), bytes.size());
}

std::string Json(const google::protobuf::Message& m) {
  google::protobuf::util::JsonPrintOptions options;
  options.preserve_proto_field_names = true;  // as the REST routes read them
  std::string out;
  (void)google::protobuf::util::MessageToJsonString(m, &out, options);
  return out;
}

// The session up to (not including) time t_s.
format::SessionFile Before(const format::SessionFile& file, double t_s) {
  format::SessionFile out;
  out.device = file.device;
  for (const EpochMeasurement& e : file.epochs)
    if (e.t_s < t_s) out.epochs.push_back(e);
  ImuBlock block;
  block.first_k = file.imu.front().first_k;
  for (size_t i = 0; i < file.imu.front().rho_rad.size(); ++i)
    if (file.device.imu.SampleTime(block.first_k + static_cast<int64_t>(i)) < t_s)
      block.rho_rad.push_back(file.imu.front().rho_rad[i]);
  out.imu.push_back(block);
  return out;
}

// fuzz_ingest's framing: a flag byte, a 16-bit little-endian length, the packet.
std::string Frame(uint8_t flags, const v1::IngestRequest& packet) {
  const std::string bytes = packet.SerializeAsString();
  std::string out(1, static_cast<char>(flags));
  out += static_cast<char>(bytes.size() & 0xff);
  out += static_cast<char>((bytes.size() >> 8) & 0xff);
  return out + bytes;
}

constexpr uint8_t kNextSequence = 1, kThisSession = 2, kFinish = 4, kRepeat = 8;

}  // namespace

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: %s CORPUS_DIR (tests/fuzz/corpus)\n", argv[0]);
    return 2;
  }
  const fs::path root(argv[1]);
  const format::SessionFile& file = fuzz::FuzzSession().file;

  // fuzz_session_file: the whole session, its first two epochs, its header alone, a gap in its IMU stream.
  const fs::path sf = root / "fuzz_session_file";
  Write(sf, "seed-session.jsonl", format::FormatSession(file, 40));
  Write(sf, "seed-two-epochs.jsonl", format::FormatSession(Before(file, 6.0), 40));
  format::SessionFile header_only;
  header_only.device = file.device;
  Write(sf, "seed-header-only.jsonl", format::FormatSession(header_only));
  format::SessionFile gap = Before(file, 11.0);
  gap.truth.reset();
  ImuBlock tail;
  tail.first_k = 60;
  tail.rho_rad.assign(gap.imu.front().rho_rad.begin() + 60, gap.imu.front().rho_rad.end());
  gap.imu.front().rho_rad.resize(55);
  gap.imu.push_back(tail);
  Write(sf, "seed-imu-gap.jsonl", format::FormatSession(gap, 40));

  // fuzz_rest_json: a body of each POST route, the first byte naming the route.
  const fs::path rj = root / "fuzz_rest_json";
  v1::OpenSessionRequest open;
  *open.mutable_header() = fuzz::FuzzHeader();
  open.set_session_key("station-7/2026-02-10T19:00Z");
  Write(rj, "seed-open.json", std::string(1, '\0') + Json(open));
  Write(rj, "seed-open-empty.json", std::string(1, '\0'));
  const std::vector<v1::IngestRequest> packets =
      adapter::BuildPackets(file.device, file.epochs, file.imu, 30);
  v1::IngestRequest with_epoch = packets.front();
  with_epoch.set_session_id(fuzz::kPathSessionId);
  with_epoch.mutable_imu()->mutable_rho_rad()->Truncate(3 * 4);
  Write(rj, "seed-ingest.json", std::string(1, '\1') + Json(with_epoch));
  v1::IngestRequest imu_only = packets.back();
  imu_only.mutable_imu()->mutable_rho_rad()->Truncate(3 * 5);
  Write(rj, "seed-ingest-imu.json", std::string(1, '\1') + Json(imu_only));
  Write(rj, "seed-finish.json", std::string(1, '\2') + "{}");
  v1::FinishSessionRequest finish;
  finish.set_session_id(fuzz::kPathSessionId);
  Write(rj, "seed-finish-id.json", std::string(1, '\2') + Json(finish));
  v1::CancelSessionRequest cancel;
  cancel.set_reason("the stand stopped: \"axis 2\" fault");
  Write(rj, "seed-cancel.json", std::string(1, '\3') + Json(cancel));

  // fuzz_ingest: the whole session then its finish; its first packets, one sent twice; its packets with
  // their own sequence numbers, the second before the first.
  const fs::path in = root / "fuzz_ingest";
  std::string all;
  for (size_t i = 0; i < packets.size(); ++i)
    all += Frame(kNextSequence | kThisSession | (i + 1 == packets.size() ? kFinish : 0), packets[i]);
  Write(in, "seed-session-finish.bin", all);
  Write(in, "seed-repeat.bin",
        Frame(kNextSequence | kThisSession, packets[0]) +
            Frame(kNextSequence | kThisSession | kRepeat, packets[1]) + Frame(kThisSession, packets[1]));
  Write(in, "seed-out-of-order.bin",
        Frame(kThisSession, packets[1]) + Frame(kThisSession, packets[0]) + Frame(kThisSession, packets[1]));
  return 0;
}
