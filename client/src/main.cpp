// astrocal — the operator's command line.
#include <CLI/CLI.hpp>
#include <cstdio>
#include <cstdlib>
#include <iostream>

#include "astrocal/adapter/grpc_runtime.h"
#include "astrocal/core/build_info.h"
#include "exit_codes.h"
#include "grpc_client.h"
#include "report_command.h"
#include "server_commands.h"
#include "simulate_command.h"
#include "solve_command.h"
#include "watch_command.h"

int main(int argc, char** argv) {
  astrocal::adapter::PrepareGrpcRuntime();
  CLI::App app{"astrocal — calibration of the star unit against the IMU of astro-inertial navigation units"};
  app.set_version_flag("--version", "astrocal " + astrocal::VersionLine());
  app.require_subcommand(1);
  int exit_code = astrocal::cli::kExitOk;
  astrocal::cli::AddSolveCommand(app, exit_code);
  astrocal::cli::AddSimulateCommand(app, exit_code);
  astrocal::cli::AddMonteCarloCommand(app, exit_code);
  astrocal::cli::AddLineCommand(app, exit_code);
  astrocal::cli::AddStreamCommand(app, exit_code);
  astrocal::cli::AddGetCommand(app, exit_code);
  astrocal::cli::AddTypeCommand(app, exit_code);
  astrocal::cli::AddWatchCommand(app, exit_code);
  astrocal::cli::AddListCommand(app, exit_code);
  astrocal::cli::AddReportCommand(app, exit_code);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    const int code = app.exit(e);
    // Usage errors are bad input for scripts (exit 3); --help and --version are success.
    return code == 0 ? 0 : astrocal::cli::kExitBadInput;
  } catch (const std::exception& e) {
    // A programmer's error, not the data's: say so instead of aborting.
    std::cerr << "astrocal: internal error: " << e.what()
              << " (please report it with the command that caused it)\n";
    return astrocal::cli::kExitFailure;
  }
  if (astrocal::cli::GrpcChannelMade()) {
    // gRPC's threads may still be inside OpenSSL (a handshake that failed or was given up): exit handlers
    // would clean OpenSSL up under them. What the command printed is flushed; the process ends at once.
    std::cout.flush();
    std::cerr.flush();
    std::fflush(nullptr);
    std::_Exit(exit_code);
  }
  return exit_code;
}
