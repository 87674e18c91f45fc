// rigloc-health: the health probe of a container or an orchestrator. Asks grpc.health.v1 over
// plaintext at the address a running rigloc-server wrote to its --health-file (or at --address)
// and exits 0 when the answer is SERVING. It links gRPC and nothing of the localizer, so that the
// server's image needs no client libraries for its HEALTHCHECK.
//
// Exit codes: 0 SERVING (with --any-status: any answer, for a liveness probe, which must not
// restart a server that is only saturated or draining); 1 not serving, no answer, or no address
// yet (the server is still loading its map); 2 bad usage.
#include <grpcpp/grpcpp.h>

#include <chrono>
#include <cstdlib>
#include <fstream>
#include <iostream>
#include <string>

#include "core/util/error.h"
#include "core/util/flags.h"
#include "grpc/health/v1/health.grpc.pb.h"

namespace {

const char* StatusName(grpc::health::v1::HealthCheckResponse::ServingStatus status) {
  switch (status) {
    case grpc::health::v1::HealthCheckResponse::SERVING: return "SERVING";
    case grpc::health::v1::HealthCheckResponse::NOT_SERVING: return "NOT_SERVING";
    case grpc::health::v1::HealthCheckResponse::SERVICE_UNKNOWN: return "SERVICE_UNKNOWN";
    default: return "UNKNOWN";
  }
}

// The first line of `path`, or "" when it does not exist (the server has not written it yet).
std::string ReadAddress(const std::string& path) {
  std::ifstream file(path);
  std::string line;
  if (!file || !std::getline(file, line)) return "";
  while (!line.empty() && (line.back() == '\r' || line.back() == ' ')) line.pop_back();
  return line;
}

}  // namespace

int main(int argc, char** argv) {
  using namespace rigloc;
  const char* env_file = std::getenv("RIGLOC_HEALTH_FILE");
  Flags flags(
      "rigloc-health [--file PATH | --address HOST:PORT] [--service NAME] [--timeout S] [--any-status]\n"
      "Asks a rigloc-server's plaintext health service (--health-listen) and exits 0 when it is "
      "SERVING, 1 when not, 2 on bad usage.");
  flags.AddString("file", env_file ? env_file : "",
                  "the server's --health-file, which holds the address to ask (default: $RIGLOC_HEALTH_FILE)");
  flags.AddString("address", "", "host:port to ask instead of the file's address");
  flags.AddString("service", "", "the health service name (\"\": the whole server; e.g. rigloc.v1.SessionStore)");
  flags.AddDouble("timeout", 2, "seconds to wait for the answer");
  flags.AddBool("any-status", false, "exit 0 for any answer (a liveness probe: the process is alive)");
  int code = 2;
  try {
    if (!flags.Parse(std::vector<std::string>(argv + 1, argv + argc))) {
      std::cout << flags.Help();
      return 0;
    }
    RIGLOC_CHECK_INPUT(flags.GetDouble("timeout") > 0, "flag --timeout: ", flags.GetDouble("timeout"),
                       " is not positive");
    std::string address = flags.GetString("address");
    if (address.empty()) {
      RIGLOC_CHECK_INPUT(!flags.GetString("file").empty(),
                         "give --address, or --file (or $RIGLOC_HEALTH_FILE): the server's --health-file");
      address = ReadAddress(flags.GetString("file"));
      code = 1;  // from here on, a failure is "not serving", not bad usage
      if (address.empty()) {
        std::cout << "no health address in " << flags.GetString("file")
                  << " (the server is not serving yet, or it has no --health-file)\n";
        return 1;
      }
    }
    code = 1;
    const auto channel = grpc::CreateChannel(address, grpc::InsecureChannelCredentials());
    const auto stub = grpc::health::v1::Health::NewStub(channel);
    grpc::ClientContext context;
    context.set_deadline(std::chrono::system_clock::now() +
                         std::chrono::microseconds(static_cast<long long>(flags.GetDouble("timeout") * 1e6)));
    grpc::health::v1::HealthCheckRequest request;
    request.set_service(flags.GetString("service"));
    grpc::health::v1::HealthCheckResponse response;
    const grpc::Status status = stub->Check(&context, request, &response);
    if (!status.ok()) {
      std::cout << address << ": no answer (" << status.error_code() << ": " << status.error_message() << ")\n";
      return 1;
    }
    std::cout << address << ": " << StatusName(response.status()) << "\n";
    return response.status() == grpc::health::v1::HealthCheckResponse::SERVING || flags.GetBool("any-status")
               ? 0
               : 1;
  } catch (const InputError& error) {
    std::cerr << "rigloc-health: " << error.what() << "\n";
    return code;
  }
}
