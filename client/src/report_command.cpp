#include "report_command.h"

#include <filesystem>
#include <fstream>
#include <iostream>

#include "astrocal/core/calibration.h"
#include "astrocal/format/calibration_json.h"
#include "astrocal/format/session_file.h"
#include "astrocal/v1/calibration.grpc.pb.h"
#include "exit_codes.h"
#include "grpc_client.h"
#include "report.h"

namespace astrocal::cli {

namespace {

struct ReportArgs {
  std::string source, output = "report.html";
  ConnectionOptions connection{.server = ""};  // no default: a SOURCE that is not a file wants --server
  int version = 0;
};

int RunReport(const ReportArgs& args) {
  nlohmann::json doc;
  if (std::filesystem::exists(args.source)) {
    auto file = format::ReadSessionFile(args.source);
    if (!file.ok()) {
      std::cerr << "astrocal report: " << file.status().message() << "\n";
      return kExitBadInput;
    }
    auto cal = IncrementalCalibration::Create(file->device);
    Status st = cal.ok() ? ReplaySession(file->epochs, file->imu, *cal) : cal.status();
    if (!st.ok()) {
      std::cerr << "astrocal report: " << args.source << ": " << st.message() << "\n";
      return kExitBadInput;
    }
    auto result = cal->Solve();
    if (!result.ok()) {
      std::cerr << "astrocal report: " << args.source << ": " << result.status().message() << "\n";
      return result.status().code() == StatusCode::kFailedPrecondition ? kExitConditionFailed : kExitBadInput;
    }
    nlohmann::ordered_json d = format::CalibrationToJson(*result);
    d["artefacts"] = format::CalibrationArtefactsToJson(*result);
    doc = nlohmann::json::parse(d.dump());
  } else if (!args.connection.server.empty()) {
    v1::Calibration cal;
    if (const int code = FetchCalibration("report", args.connection, args.source, args.version, &cal);
        code != kExitOk)
      return code;
    doc = nlohmann::json::parse(cal.calibration_json());
  } else {
    std::cerr << "astrocal report: " << args.source
              << " is not a file; to report a stored calibration by serial, give --server\n";
    return kExitBadInput;
  }
  std::ofstream out(args.output, std::ios::binary);
  out << RenderReportHtml(doc);
  if (!out) {
    std::cerr << "astrocal report: cannot write " << args.output << "\n";
    return kExitFailure;
  }
  std::cout << "report written to " << std::filesystem::absolute(args.output).string() << "\n";
  return kExitOk;
}

}  // namespace

void AddReportCommand(CLI::App& app, int& exit_code) {
  auto args = std::make_shared<ReportArgs>();
  CLI::App* cmd =
      app.add_subcommand("report", "Write an HTML report with the paper's figures (one self-contained page)");
  cmd->add_option("SOURCE", args->source, "session file (solved offline), or a unit serial with --server")
      ->required();
  AddConnectionOptions(cmd, &args->connection);
  cmd->add_option("--version", args->version, "calibration version (default: the latest)");
  cmd->add_option("-o,--output", args->output, "HTML file to write")->capture_default_str();
  cmd->callback([args, &exit_code] { exit_code = RunReport(*args); });
}

}  // namespace astrocal::cli
