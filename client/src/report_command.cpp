#include "report_command.h"

#include <filesystem>
#include <fstream>
#include <iostream>

#include "acceptance_options.h"
#include "astrocal/adapter/convert.h"
#include "astrocal/adapter/document_json.h"
#include "astrocal/core/calibration.h"
#include "astrocal/core/so3.h"
#include "astrocal/core/utc.h"
#include "astrocal/format/session_file.h"
#include "astrocal/report/report.h"
#include "astrocal/v1/calibration.grpc.pb.h"
#include "exit_codes.h"
#include "grpc_client.h"

namespace astrocal::cli {

using report::RenderReportHtml;
using report::ReportContext;

namespace {

using nlohmann::json;

struct ReportArgs {
  std::string source, output = "report.html";
  ConnectionOptions connection{.server = ""};  // no default: a SOURCE that is not a file wants --server
  int version = 0;
  std::string estimator = EstimatorKindName(kDefaultEstimator);
  AcceptanceArgs acceptance;  // SPEC §17, for a session file
  std::string unit_type;      // --type: a unit type's report (SPEC §20) instead of a unit's
  int baseline = 0;
};

// The document of a session that gave no calibration: the keys of the stored document that need no β (the
// condition, the increments, Fig. 2a, the increments' axes), and "error" instead of β.
json FailedSessionDocument(const IncrementalCalibration& cal, const Status& why,
                           const std::string& estimator) {
  v1::Condition condition;
  adapter::ToProto(cal.condition(), &condition);
  v1::IncrementCounts counts;
  adapter::ToProto(cal.increments(), cal.rejected(), cal.dropped_epochs(), &counts);
  const auto vector = [](const Vector3d& v) { return json::array({v.x(), v.y(), v.z()}); };
  nlohmann::ordered_json d = {{"serial", cal.device().serial},
                              {"estimator", estimator},
                              {"error", {{"code", StatusCodeName(why.code())}, {"message", why.message()}}},
                              {"condition", adapter::RenderDocument(condition)},
                              {"increments", adapter::RenderDocument(counts)},
                              {"session_start_utc", FormatUtc(cal.device().t0_utc)},
                              {"imu_samples", cal.samples_integrated()}};
  // Fig. 2a needs no β: the §9 checks before calibration of core, with any estimate (its other figures
  // are not used).
  const ValidationFigures v =
      ComputeValidation(cal.epochs(), cal.increments(), BetaEstimate{}, Matrix3d::Zero());
  json before = json::array();
  for (const IncrementCheck& c : v.before_calibration)
    before.push_back({{"to_epoch", c.to_epoch_n},
                      {"t_s", c.t_s},
                      {"phi_difference_arcsec", c.phi_difference_rad * so3::kRadToArcsec},
                      {"sigma_sum_arcsec", c.sigma_sum_rad * so3::kRadToArcsec}});
  d["validation"] = {{"before_calibration", before},
                     {"increments_beyond_3sigma_before", v.increments_beyond_3sigma_before}};
  json epochs = json::array(), increments = json::array();
  for (const EpochAttitude& e : cal.epochs())
    epochs.push_back({{"n", e.n}, {"t_s", e.t_s}, {"stars", e.star_count}});
  for (const Increment& i : cal.increments())
    increments.push_back({{"from_epoch", i.from_epoch_n},
                          {"to_epoch", i.to_epoch_n},
                          {"first_sample", i.first_sample},
                          {"last_sample", i.last_sample},
                          {"phi_imu_rad", i.phi_imu_rad},
                          {"phi_avu_rad", i.phi_avu_rad},
                          {"axis_mf", vector(i.axis_mf)},
                          {"axis_vf", vector(i.axis_vf)}});
  d["artefacts"] = {{"epochs", epochs}, {"increments", increments}};
  return json::parse(d.dump());
}

CalibrationOptions ReportOptions(EstimatorKind kind, const AcceptanceLimits& acceptance) {
  CalibrationOptions options;
  options.estimator.kind = kind;
  options.acceptance = acceptance;
  return options;
}

// From a session file: its calibration, or (exit 2, 3 or 5) the report of a session that gave none.
int DocumentFromFile(const ReportArgs& args, const AcceptanceLimits& acceptance, json* doc,
                     ReportContext* ctx) {
  const std::optional<EstimatorKind> kind = ParseEstimatorKind(args.estimator);
  auto file = format::ReadSessionFile(args.source);
  if (!file.ok()) {
    std::cerr << "astrocal report: " << file.status().message() << "\n";
    return kExitBadInput;
  }
  auto cal = IncrementalCalibration::Create(file->device,
                                            ReportOptions(kind.value_or(kDefaultEstimator), acceptance));
  Status st = cal.ok() ? ReplaySession(file->epochs, file->imu, *cal) : cal.status();
  if (!st.ok()) {
    std::cerr << "astrocal report: " << args.source << ": " << st.message() << "\n";
    return kExitBadInput;
  }
  ctx->source = "file " + std::filesystem::absolute(args.source).lexically_normal().string();
  // The session's start, epochs, duration and IMU samples come from the document, as in the server's report
  // of the same data (issue 25): one count, the core's.
  auto result = cal->Solve();
  if (!result.ok()) {
    std::cerr << "astrocal report: " << args.source << ": " << result.status().message() << "\n";
    *doc = FailedSessionDocument(*cal, result.status(), args.estimator);
    return ExitForSolveStatus(result.status().code());
  }
  *doc = json::parse(adapter::DocumentJson(adapter::ToProto(*result, /*with_artefacts=*/true)));
  return kExitOk;
}

// `astrocal report --type UNIT_TYPE --server …`: the unit type's statistics and control charts.
int RunTypeReport(const ReportArgs& args) {
  if (args.connection.server.empty() || !args.source.empty()) {
    std::cerr
        << "astrocal report: --type reports a unit type stored on a server: give --server and no SOURCE\n";
    return kExitBadInput;
  }
  v1::TypeStatistics statistics;
  if (int code = FetchTypeStatistics("report", args.connection, args.unit_type, args.baseline, &statistics);
      code != kExitOk)
    return code;
  ReportContext ctx;
  ctx.source = "server " + args.connection.server;
  std::ofstream out(args.output, std::ios::binary);
  out << RenderTypeReportHtml(json::parse(TypeStatisticsJson(statistics)), ctx);
  if (!out) {
    std::cerr << "astrocal report: cannot write " << args.output << "\n";
    return kExitFailure;
  }
  std::cout << "unit type report written to " << std::filesystem::absolute(args.output).string() << "\n";
  return kExitOk;
}

int RunReport(const ReportArgs& args, bool type_given, bool baseline_given, bool version_given) {
  if (type_given && args.unit_type.empty()) {
    std::cerr << "astrocal report: --type is empty: name the unit type as session headers name it\n";
    return kExitBadInput;
  }
  if (type_given && version_given) {
    std::cerr
        << "astrocal report: --version is a unit's calibration version, not a unit type's: leave it out "
           "with --type\n";
    return kExitBadInput;
  }
  if (baseline_given && !type_given) {
    std::cerr << "astrocal report: --baseline is for a unit type's report: give --type too\n";
    return kExitBadInput;
  }
  if (type_given) return RunTypeReport(args);
  if (args.source.empty()) {
    std::cerr
        << "astrocal report: give a SOURCE (a session file, or a unit serial with --server), or --type\n";
    return kExitBadInput;
  }
  json doc;
  ReportContext ctx;
  int code = kExitOk;
  if (std::filesystem::exists(args.source)) {
    const Result<AcceptanceLimits> acceptance = AcceptanceOf(args.acceptance);
    if (!acceptance.ok()) {
      std::cerr << "astrocal report: " << acceptance.status().message() << "\n";
      return kExitBadInput;
    }
    code = DocumentFromFile(args, *acceptance, &doc, &ctx);
    if (doc.is_null()) return code;  // nothing to report: the file could not be read
  } else if (!args.connection.server.empty()) {
    v1::Calibration cal;
    if (code = FetchCalibration("report", args.connection, args.source, args.version, &cal); code != kExitOk)
      return code;
    doc = json::parse(cal.calibration_json());
    ctx.source = "server " + args.connection.server;
  } else {
    std::cerr << "astrocal report: " << args.source
              << " is not a file; to report a stored calibration by serial, give --server\n";
    return kExitBadInput;
  }
  std::ofstream out(args.output, std::ios::binary);
  out << RenderReportHtml(doc, ctx);
  if (!out) {
    std::cerr << "astrocal report: cannot write " << args.output << "\n";
    return kExitFailure;
  }
  std::cout << (code == kExitOk ? "report" : "report of a session without a calibration") << " written to "
            << std::filesystem::absolute(args.output).string() << "\n";
  return code;
}

}  // namespace

void AddReportCommand(CLI::App& app, int& exit_code) {
  auto args = std::make_shared<ReportArgs>();
  CLI::App* cmd =
      app.add_subcommand("report", "Write an HTML report with the paper's figures (one self-contained page)");
  cmd->add_option("SOURCE", args->source, "session file (solved offline), or a unit serial with --server");
  CLI::Option* type = cmd->add_option(
      "--type", args->unit_type,
      "a unit type's report instead (with --server, no SOURCE): its control charts, SPEC §20");
  CLI::Option* baseline =
      cmd->add_option("--baseline", args->baseline, "with --type: control limits from the first N units")
          ->check(CLI::Range(2, 100000));
  AddConnectionOptions(cmd, &args->connection);
  CLI::Option* version =
      cmd->add_option("--version", args->version, "calibration version (default: the latest)");
  cmd->add_option("--estimator", args->estimator,
                  "estimator of an offline solve (a FILE): paper, weighted, robust or batch")
      ->capture_default_str()
      ->check(CLI::IsMember(EstimatorKindNames()));
  AddAcceptanceOptions(cmd, &args->acceptance);
  cmd->add_option("-o,--output", args->output, "HTML file to write")->capture_default_str();
  cmd->footer(
      "A FILE whose session gives no calibration still gets its report (the condition, the missing axis, the "
      "advice, no β), with the exit code of `astrocal solve`: 2 when the two-distinct-axes condition fails.");
  cmd->callback([args, &exit_code, type, baseline, version] {
    exit_code = RunReport(*args, type->count() > 0, baseline->count() > 0, version->count() > 0);
  });
}

}  // namespace astrocal::cli
