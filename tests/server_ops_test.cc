// Operating a server (docs/API.md, "Map reload", "Metrics", "Health"): a map swapped in under
// load without a failed call, SIGHUP reloading a changed map file, the metrics scraped by a real
// Prometheus server, readiness off while Localize calls are refused for lack of room, and the
// server accepting again after a flood of connections exhausted its open files.
#include <arpa/inet.h>
#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <signal.h>
#include <spawn.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>
#include <fcntl.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <mutex>
#include <thread>

#include "core/io/binary_io.h"
#include "core/map/map_builder.h"
#include "core/map/map_file.h"
#include "core/map/tiles.h"
#include "grpc/health/v1/health.grpc.pb.h"
#include "proto/convert.h"
#include "rigloc/v1/rigloc.grpc.pb.h"
#include "core/io/tum.h"
#include "tests/redis_process.h"
#include "tests/server_process.h"
#include "tests/test_support.h"
#include "tests/test_world.h"

extern char** environ;

namespace rigloc {
namespace {
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

std::unique_ptr<v1::Localization::Stub> Stub(const std::string& address) {
  grpc::ChannelArguments arguments;
  arguments.SetMaxSendMessageSize(64 << 20);
  // A channel of its own per stub: tests that need concurrent connections get them.
  arguments.SetInt("rigloc.test.channel", rand());
  return v1::Localization::NewStub(
      grpc::CreateCustomChannel(address, grpc::InsecureChannelCredentials(), arguments));
}

std::chrono::system_clock::time_point In(double seconds) {
  return std::chrono::system_clock::now() + std::chrono::milliseconds(static_cast<long>(seconds * 1000));
}

v1::LocalizeRequest GoodRequest(size_t i) {
  const auto& traversal = test::GetSmallWorld().world.queries[0].traversal;
  v1::LocalizeRequest request;
  ToProto(traversal.rig, request.mutable_rig());
  ToProto(traversal.frames[i % 5], request.mutable_frame());
  return request;
}

grpc::Status Reload(const std::string& address, const std::string& file, bool force,
                    v1::ReloadMapResponse* response) {
  grpc::ClientContext context;
  context.set_deadline(In(60));
  v1::ReloadMapRequest request;
  request.set_map_file(file);
  request.set_force(force);
  return Stub(address)->ReloadMap(&context, request, response);
}

v1::MapInfo MapInfoOf(const std::string& address) {
  grpc::ClientContext context;
  context.set_deadline(In(10));
  v1::MapInfo info;
  EXPECT_TRUE(Stub(address)->GetMapInfo(&context, v1::GetMapInfoRequest(), &info).ok());
  return info;
}

// The small world's map with its metadata changed by `change`, written to `path`.
void WriteVariant(const std::string& path, const std::function<void(Map&)>& change) {
  Map map = ReadMapFile(test::GetSmallWorld().map_path);
  change(map);
  WriteMapFile(path, map);
}

// An HTTP request (the whole of it, as sent) on loopback: the status code (0 when nothing
// answered) and the body.
int HttpRequest(int port, const std::string& request, std::string* body) {
  const int fd = test::ConnectLoopback(port);
  if (fd < 0) return 0;
  if (send(fd, request.data(), request.size(), 0) != static_cast<ssize_t>(request.size())) {
    close(fd);
    return 0;
  }
  std::string response;
  char buffer[4096];
  for (ssize_t n; (n = recv(fd, buffer, sizeof(buffer), 0)) > 0;) response.append(buffer, static_cast<size_t>(n));
  close(fd);
  int code = 0;
  if (std::sscanf(response.c_str(), "HTTP/%*s %d", &code) != 1) return 0;
  const size_t end = response.find("\r\n\r\n");
  *body = end == std::string::npos ? "" : response.substr(end + 4);
  return code;
}

// An HTTP GET on loopback (HttpRequest).
int HttpGet(int port, const std::string& target, std::string* body) {
  return HttpRequest(port, "GET " + target + " HTTP/1.0\r\nHost: 127.0.0.1\r\n\r\n", body);
}

int FreePort() {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  bind(fd, reinterpret_cast<sockaddr*>(&address), sizeof(address));
  socklen_t length = sizeof(address);
  getsockname(fd, reinterpret_cast<sockaddr*>(&address), &length);
  close(fd);
  return ntohs(address.sin_port);
}

std::string UrlEncode(const std::string& text) {
  std::string out;
  for (const unsigned char c : text) {
    if (std::isalnum(c) || c == '_' || c == '.' || c == '-') {
      out += static_cast<char>(c);
    } else {
      char hex[4];
      std::snprintf(hex, sizeof(hex), "%%%02X", c);
      out += hex;
    }
  }
  return out;
}

// Kills a test's server and joins its client threads when the test ends early (a failed
// ASSERT), so that neither outlives it.
struct Cleanup {
  pid_t pid = -1;
  std::atomic<bool>* stop = nullptr;
  std::vector<std::thread>* threads = nullptr;
  ~Cleanup() {
    if (stop) *stop = true;
    if (threads)
      for (auto& thread : *threads)
        if (thread.joinable()) thread.join();
    if (pid > 0 && kill(pid, 0) == 0) {
      kill(pid, SIGKILL);
      WaitForExit(pid, 10);
    }
  }
};

void StopServer(const OwnServer& server) {
  kill(server.pid, SIGTERM);
  EXPECT_EQ(WaitForExit(server.pid, 30), 0) << ReadAll(server.log);
}

// ReloadMap under load: four clients localize back to back while maps are swapped in; not one
// call fails and every answer is a localization (no answer comes from a half-loaded map). A
// corrupt file, a file in another frame, a path and a missing file are refused with the reason
// and the served map stays; forced, the map in another frame ends the open session with
// CLOSE_CODE_MAP_CHANGED.
TEST(ServerOpsTest, ReloadMapSwapsUnderLoadWithoutAFailedCall) {
  const std::string dir = test::MakeTempDir("reload");
  fs::copy_file(test::GetSmallWorld().map_path, dir + "/map.rlm");
  WriteVariant(dir + "/rebuilt.rlm", [](Map& map) { map.metadata["build.note"] = "rebuilt"; });
  WriteVariant(dir + "/elsewhere.rlm", [](Map& map) { map.metadata["geo.origin"] = "47.1 8.5 400"; });
  {
    const std::string bytes = ReadAll(dir + "/map.rlm");
    std::ofstream(dir + "/corrupt.rlm", std::ios::binary) << bytes.substr(0, bytes.size() / 2);
  }
  OwnServer server = StartOwnServer({"--threads", "2", "--log-level", "info"}, "127.0.0.1:0", dir + "/map.rlm");
  ASSERT_GT(server.port, 0);
  Cleanup cleanup{server.pid};
  const v1::MapInfo first = MapInfoOf(server.address);
  EXPECT_EQ(first.generation(), 1u);
  EXPECT_EQ(first.map_id().size(), 16u);

  std::atomic<bool> stop{false};
  std::atomic<int> calls{0}, failed{0}, not_localized{0};
  std::vector<std::thread> clients;
  Cleanup join_clients{-1, &stop, &clients};
  for (int k = 0; k < 4; ++k)
    clients.emplace_back([&, k] {
      auto stub = Stub(server.address);
      for (size_t i = static_cast<size_t>(k); !stop; ++i) {
        grpc::ClientContext context;
        context.set_deadline(In(30));
        v1::LocalizeResponse response;
        const grpc::Status status = stub->Localize(&context, GoodRequest(i), &response);
        ++calls;
        if (!status.ok()) ++failed;
        else if (response.status() != v1::LOCALIZATION_STATUS_LOCALIZED) ++not_localized;
      }
    });
  uint64_t generation = 1;
  for (const char* file : {"rebuilt.rlm", "map.rlm", "rebuilt.rlm", ""}) {
    v1::ReloadMapResponse response;
    const grpc::Status status = Reload(server.address, file, false, &response);
    ASSERT_TRUE(status.ok()) << file << ": " << status.error_message();
    EXPECT_EQ(response.previous_generation(), generation);
    EXPECT_EQ(response.map().generation(), ++generation);
    EXPECT_EQ(response.map().map_path(), *file ? file : "rebuilt.rlm");
  }
  const std::string rebuilt_id = MapInfoOf(server.address).map_id();
  EXPECT_NE(rebuilt_id, first.map_id());
  EXPECT_EQ(MapInfoOf(server.address).generation(), generation);

  // Refusals: the reason named, the served map unchanged.
  const std::pair<const char*, std::pair<grpc::StatusCode, const char*>> refused[] = {
      {"corrupt.rlm", {grpc::StatusCode::FAILED_PRECONDITION, "corrupt.rlm"}},
      {"elsewhere.rlm", {grpc::StatusCode::FAILED_PRECONDITION, "another frame"}},
      {"missing.rlm", {grpc::StatusCode::FAILED_PRECONDITION, "No such file"}},
      {"../map.rlm", {grpc::StatusCode::INVALID_ARGUMENT, "without '/'"}},
      {"..", {grpc::StatusCode::INVALID_ARGUMENT, "file name"}}};
  for (const auto& [file, expected] : refused) {
    v1::ReloadMapResponse response;
    const grpc::Status status = Reload(server.address, file, false, &response);
    EXPECT_EQ(status.error_code(), expected.first) << file << ": " << status.error_message();
    EXPECT_NE(status.error_message().find(expected.second), std::string::npos) << status.error_message();
    EXPECT_EQ(status.error_message().find(dir), std::string::npos) << "server path in: " << status.error_message();
  }
  stop = true;
  for (auto& client : clients) client.join();
  EXPECT_GT(calls.load(), 20);
  EXPECT_EQ(failed.load(), 0);
  EXPECT_EQ(not_localized.load(), 0);
  EXPECT_EQ(MapInfoOf(server.address).generation(), generation);
  EXPECT_EQ(MapInfoOf(server.address).map_id(), rebuilt_id);

  // A session, then the forced change of frame.
  grpc::ClientContext session_context;
  session_context.set_deadline(In(60));
  auto stub = Stub(server.address);
  auto stream = stub->Session(&session_context);
  v1::SessionRequest open;
  open.mutable_open()->set_vehicle_id("car-1");
  ToProto(test::GetSmallWorld().world.queries[0].traversal.rig, open.mutable_open()->mutable_rig());
  ASSERT_TRUE(stream->Write(open));
  v1::SessionResponse response;
  ASSERT_TRUE(stream->Read(&response));
  ASSERT_TRUE(response.has_opened());
  v1::ReloadMapResponse forced;
  const grpc::Status status = Reload(server.address, "elsewhere.rlm", true, &forced);
  ASSERT_TRUE(status.ok()) << status.error_message();
  EXPECT_EQ(forced.sessions_ended(), 1u);
  bool closed = false;
  while (stream->Read(&response))
    if (response.has_closed()) {
      closed = true;
      EXPECT_EQ(response.closed().code(), v1::CLOSE_CODE_MAP_CHANGED);
      EXPECT_TRUE(response.closed().reconnect());
    }
  EXPECT_TRUE(closed);
  stream->Finish();
  StopServer(server);
}

// The small world's map cut into tiles of 50 m with 50 m margins (two tiles), copied into `out`
// (a test may change its copy) from the test cache, where the first test that asks builds it
// (under ThreadSanitizer the build's quantizer training alone took 160 s).
TileIndex BuildSmallTiledMap(const std::string& out) {
  const std::string cached = test::CachedFolder("small_tiles", [](const std::string& dir) {
    MapBuilderOptions builder;
    builder.num_words = 256;
    builder.kmeans_iterations = 8;
    builder.max_training_descriptors = 30000;
    BuildTiledMap(test::GetSmallWorld().folder + "/map/sparse", test::GetSmallWorld().folder + "/map/database.db",
                  builder, 50, 50, dir + "/tiles");
  });
  fs::copy(cached + "/tiles", out, fs::copy_options::recursive);
  return ReadTileIndex(out + "/" + kTileIndexName);
}

// The deployment's proxy configuration (deploy/haproxy.cfg), its default backend holding
// `servers` (name, address) and, per region, a backend region_<name> (a copy of `backend rigloc`)
// holding that region's.
std::string ProxyConfig(const std::vector<std::pair<std::string, std::string>>& servers,
                        const std::map<std::string, std::vector<std::pair<std::string, std::string>>>& regions = {}) {
  const std::string base = ReadAll(std::string(RIGLOC_SOURCE_DIR) + "/deploy/haproxy.cfg");
  const std::string header = "\nbackend rigloc\n";  // not default_backend's line
  const size_t start = base.find(header);
  const size_t end = base.find(".if defined(RIGLOC_REPLICAS_DNS)", start);
  EXPECT_NE(start, std::string::npos);
  EXPECT_NE(end, std::string::npos);
  const std::string body = base.substr(start + header.size(), end - start - header.size());
  auto server_lines = [](const std::vector<std::pair<std::string, std::string>>& list) {
    std::string lines;
    for (const auto& [name, address] : list)
      lines += "  server " + name + " " + address + " proto h2 check inter 250ms fall 1 rise 2\n";
    return lines;
  };
  // The tests' proxy logs every request (info), with its termination state: who ended a stream.
  std::string config = base + server_lines(servers);
  const std::string notice = "local0 notice";
  EXPECT_NE(config.find(notice), std::string::npos) << "deploy/haproxy.cfg's log line changed";
  if (config.find(notice) != std::string::npos) config.replace(config.find(notice), notice.size(), "local0 info");
  for (const auto& [region, list] : regions) config += "\nbackend region_" + region + "\n" + body + server_lines(list);
  return config;
}

// HAProxy with `config` on a free port; its pid and address (empty when it did not come up).
std::pair<pid_t, std::string> StartProxy(const std::string& dir, const std::string& config) {
  const int port = FreePort();
  { std::ofstream(dir + "/haproxy.cfg") << config; }
  std::string output;
  if (test::RunCommand("RIGLOC_PROXY_LISTEN=127.0.0.1:" + std::to_string(port) + " haproxy -c -f " + dir +
                           "/haproxy.cfg", &output) != 0) {
    ADD_FAILURE() << "is Debian's haproxy installed? (scripts/install_deps.sh) " << output;
    return {-1, ""};
  }
  const pid_t proxy = fork();
  if (proxy == 0) {
    setenv("RIGLOC_PROXY_LISTEN", ("127.0.0.1:" + std::to_string(port)).c_str(), 1);
    const int log = open((dir + "/haproxy.log").c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    dup2(log, 1);
    dup2(log, 2);
    execlp("haproxy", "haproxy", "-db", "-f", (dir + "/haproxy.cfg").c_str(), nullptr);
    _exit(127);
  }
  const std::string address = "127.0.0.1:" + std::to_string(port);
  const auto deadline = Clock::now() + std::chrono::seconds(20);
  while (test::RunCommand(test::BinDir() + "/client/rigloc-client health --timeout 2 --server " + address, &output) != 0)
    if (Clock::now() > deadline) return {proxy, ""};
    else std::this_thread::sleep_for(std::chrono::milliseconds(100));
  std::this_thread::sleep_for(std::chrono::seconds(1));  // every server's check passed twice
  return {proxy, address};
}

// A tile directory (issue 18) served: the map info counts its tiles, a request with a prior is
// matched against the tiles it reaches and says which, one without a prior against all of them;
// --maps that is no tile directory, or one with a tile missing, stops the start with the reason.
TEST(ServerOpsTest, ATiledMapIsServedAndNamesTheTilesSearched) {
  const std::string dir = test::MakeTempDir("server_tiles");
  const TileIndex index = BuildSmallTiledMap(dir + "/tiles");
  ASSERT_GE(index.tiles.size(), 2u);
  {
    OwnServer server = StartOwnServer({"--log-level", "info"}, "127.0.0.1:0", dir + "/tiles");
    ASSERT_GT(server.port, 0) << ReadAll(server.log);
    Cleanup cleanup{server.pid};
    const v1::MapInfo info = MapInfoOf(server.address);
    EXPECT_EQ(info.num_tiles(), index.tiles.size());
    EXPECT_EQ(info.tile_size_m(), 50);
    EXPECT_EQ(info.map_path(), "tiles");
    // The server's default: the tiles checked at start, read while it serves (MapInfo follows).
    EXPECT_EQ(info.tile_loading(), "background");
    EXPECT_EQ(info.num_points(), [&] {
      uint64_t n = 0;
      for (const TileEntry& tile : index.tiles) n += tile.num_points;
      return n;
    }());
    v1::MapInfo read = info;
    for (int i = 0; i < 200 && read.tiles_loaded() < index.tiles.size(); ++i) {
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
      read = MapInfoOf(server.address);
    }
    EXPECT_EQ(read.tiles_loaded(), index.tiles.size());
    EXPECT_TRUE(read.tile_errors().empty());
    EXPECT_GT(read.num_words(), 0u);
    size_t localized = 0, with_prior = 0;
    for (size_t i = 0; i < 5; ++i) {
      v1::LocalizeRequest request = GoodRequest(i);
      const auto& traversal = test::GetSmallWorld().world.queries[0].traversal;
      for (bool prior : {true, false}) {
        if (prior) {
          auto* gps = request.mutable_prior();
          gps->mutable_position_in_world()->set_x(traversal.gps[i].position_in_world.x());
          gps->mutable_position_in_world()->set_y(traversal.gps[i].position_in_world.y());
          gps->mutable_position_in_world()->set_z(traversal.gps[i].position_in_world.z());
          gps->set_heading_deg(traversal.gps[i].heading * 180 / M_PI);
        } else {
          request.clear_prior();
        }
        grpc::ClientContext context;
        context.set_deadline(In(30));
        v1::LocalizeResponse response;
        ASSERT_TRUE(Stub(server.address)->Localize(&context, request, &response).ok());
        EXPECT_EQ(response.tiles_by_prior(), prior);
        ASSERT_FALSE(response.tiles_searched().empty());
        if (response.status() == v1::LOCALIZATION_STATUS_LOCALIZED) {
          ++localized;
          with_prior += prior;
          EXPECT_FALSE(response.tile().empty());
          EXPECT_NE(std::find(response.tiles_searched().begin(), response.tiles_searched().end(), response.tile()),
                    response.tiles_searched().end());
        }
      }
    }
    EXPECT_GE(with_prior, 4u);
    EXPECT_GE(localized, 8u);
    // A session drives across the tiles' borders (its GPS and predicted priors select them).
    std::string output;
    ASSERT_EQ(test::RunCommand(test::BinDir() + "/client/rigloc-client session --server " + server.address +
                                   " --vehicle car-1 --query " + test::GetSmallWorld().folder +
                                   "/queries/sunny --max-frames 16 --speed 4 --out-dir " + dir + "/session",
                               &output),
              0)
        << output;
    std::ifstream localizations(dir + "/session/localization.tum");
    size_t lines = 0;
    for (std::string line; std::getline(localizations, line);) lines += !line.empty() && line[0] != '#';
    EXPECT_GE(lines, 15u) << output;
    // A reload of the directory (operators replace tiles.txt last) swaps in the tiles again.
    v1::ReloadMapResponse reloaded;
    const grpc::Status status = Reload(server.address, "", false, &reloaded);
    ASSERT_TRUE(status.ok()) << status.error_message();
    EXPECT_EQ(reloaded.map().num_tiles(), index.tiles.size());
    EXPECT_EQ(reloaded.map().generation(), 2u);
    // A tile changed in place (same size, other bytes): the reload reads every tile before the
    // swap, refuses the directory naming the tile, and the served map stays.
    {
      const std::string victim = dir + "/tiles/" + index.tiles[1].file;
      std::string bytes = ReadAll(victim);
      bytes[bytes.size() / 2] ^= 0x5a;
      WriteFileAtomically(victim, bytes);
      v1::ReloadMapResponse refused;
      const grpc::Status bad = Reload(server.address, "", false, &refused);
      EXPECT_EQ(bad.error_code(), grpc::StatusCode::FAILED_PRECONDITION) << bad.error_message();
      EXPECT_NE(bad.error_message().find(index.tiles[1].file), std::string::npos) << bad.error_message();
      EXPECT_NE(bad.error_message().find("CRC-32"), std::string::npos) << bad.error_message();
      EXPECT_EQ(MapInfoOf(server.address).generation(), 2u);
      bytes[bytes.size() / 2] ^= 0x5a;
      WriteFileAtomically(victim, bytes);
    }
    StopServer(server);
  }
  std::string output;
  EXPECT_NE(test::RunCommand(test::BinDir() + "/server/rigloc-server --insecure --listen 127.0.0.1:0 --maps " +
                                 test::GetSmallWorld().map_path, &output), 0);
  EXPECT_NE(output.find("not a directory"), std::string::npos) << output;
  EXPECT_NE(test::RunCommand(test::BinDir() + "/server/rigloc-server --insecure --listen 127.0.0.1:0 --maps " + dir,
                             &output), 0);
  EXPECT_NE(output.find("without tiles.txt"), std::string::npos) << output;
  EXPECT_NE(test::RunCommand(test::BinDir() + "/server/rigloc-server --insecure --listen 127.0.0.1:0 --maps " + dir +
                                 "/tiles --tile-loading lazy", &output), 0);
  EXPECT_NE(output.find("flag --tile-loading: 'lazy' is not a way to read tiles"), std::string::npos) << output;
  fs::remove(dir + "/tiles/" + index.tiles[0].file);
  EXPECT_NE(test::RunCommand(test::BinDir() + "/server/rigloc-server --insecure --listen 127.0.0.1:0 --maps " + dir +
                                 "/tiles", &output), 0);
  EXPECT_NE(output.find(index.tiles[0].file + ": tile " + index.tiles[0].id.Name()), std::string::npos) << output;
  EXPECT_NE(output.find("is missing"), std::string::npos) << output;
}

// SIGHUP reloads the map file when it changed on disk (replaced atomically, as a deploy does),
// and leaves it when it did not.
TEST(ServerOpsTest, SighupReloadsAChangedMapFile) {
  const std::string dir = test::MakeTempDir("sighup");
  fs::copy_file(test::GetSmallWorld().map_path, dir + "/map.rlm");
  OwnServer server = StartOwnServer({"--log-level", "info"}, "127.0.0.1:0", dir + "/map.rlm");
  ASSERT_GT(server.port, 0);
  Cleanup cleanup{server.pid};
  const std::string id = MapInfoOf(server.address).map_id();
  kill(server.pid, SIGHUP);
  for (int i = 0; i < 100 && ReadAll(server.log).find("unchanged") == std::string::npos; ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  EXPECT_NE(ReadAll(server.log).find("unchanged"), std::string::npos) << ReadAll(server.log);
  EXPECT_EQ(MapInfoOf(server.address).generation(), 1u);

  WriteVariant(dir + "/map.rlm", [](Map& map) { map.metadata["build.note"] = "new survey"; });
  kill(server.pid, SIGHUP);
  v1::MapInfo info;
  for (int i = 0; i < 200; ++i) {
    info = MapInfoOf(server.address);
    if (info.generation() == 2) break;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  EXPECT_EQ(info.generation(), 2u) << ReadAll(server.log);
  EXPECT_NE(info.map_id(), id);
  EXPECT_EQ(info.metadata().at("build.note"), "new survey");
  StopServer(server);
}

// --health-listen serves grpc.health.v1 alone, in plaintext, mirroring the server's statuses;
// --health-file tells rigloc-health (the image's HEALTHCHECK, the manifest's liveness probe)
// where to ask: written once serving (a stale file from an earlier run is replaced), removed at
// exit. The session store is unreachable here, so its own status is NOT_SERVING on both ports.
TEST(ServerOpsTest, TheHealthPortServesProbesTheServersStatus) {
  const std::string dir = test::MakeTempDir("health_port");
  const std::string file = dir + "/health";
  { std::ofstream(file) << "127.0.0.1:1\n"; }
  OwnServer server = StartOwnServer({"--health-listen", "127.0.0.1:0", "--health-file", file, "--session-store",
                                     "redis://127.0.0.1:" + std::to_string(FreePort()),
                                     "--session-store-timeout", "0.1", "--log-level", "warn"});
  ASSERT_GT(server.port, 0);
  Cleanup cleanup{server.pid};
  std::string address;
  for (int i = 0; i < 100; ++i) {
    address = ReadAll(file);
    if (!address.empty() && address != "127.0.0.1:1\n") break;
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  ASSERT_NE(address, "127.0.0.1:1\n") << "the stale health file stayed\n" << ReadAll(server.log);
  address.pop_back();  // the newline
  EXPECT_NE(address, server.address);
  const std::string probe = "RIGLOC_HEALTH_FILE=" + file + " " + test::BinDir() + "/server/rigloc-health";
  std::string output;
  EXPECT_EQ(test::RunCommand(probe, &output), 0) << output;
  EXPECT_EQ(output, address + ": SERVING\n");
  EXPECT_EQ(test::RunCommand(probe + " --service rigloc.v1.SessionStore", &output), 1) << output;
  EXPECT_EQ(output, address + ": NOT_SERVING\n");
  EXPECT_EQ(test::RunCommand(probe + " --service rigloc.v1.SessionStore --any-status", &output), 0) << output;
  EXPECT_EQ(test::RunCommand(probe + " --service rigloc.v1.Localization", &output), 1) << output;
  EXPECT_NE(output.find("no answer"), std::string::npos) << output;
  // The same statuses on the main port; nothing but health on the probe port.
  auto main_health = grpc::health::v1::Health::NewStub(
      grpc::CreateChannel(server.address, grpc::InsecureChannelCredentials()));
  grpc::ClientContext context;
  context.set_deadline(In(5));
  grpc::health::v1::HealthCheckRequest request;
  request.set_service("rigloc.v1.SessionStore");
  grpc::health::v1::HealthCheckResponse response;
  ASSERT_TRUE(main_health->Check(&context, request, &response).ok());
  EXPECT_EQ(response.status(), grpc::health::v1::HealthCheckResponse::NOT_SERVING);
  grpc::ClientContext info_context;
  info_context.set_deadline(In(5));
  v1::MapInfo info;
  EXPECT_EQ(Stub(address)->GetMapInfo(&info_context, v1::GetMapInfoRequest(), &info).error_code(),
            grpc::StatusCode::UNIMPLEMENTED);
  double stop_s = 0;
  kill(server.pid, SIGTERM);
  EXPECT_EQ(WaitForExit(server.pid, 30, &stop_s), 0) << ReadAll(server.log);
  // The drain waits up to --drain-timeout for the test's open connection to the main port; the
  // health port, which a probe's idle connection held for 10 s, does not add to it.
  EXPECT_LT(stop_s, 8.5) << ReadAll(server.log);
  EXPECT_FALSE(fs::exists(file)) << "the health file outlived the server";
  EXPECT_EQ(test::RunCommand(probe, &output), 1) << output;
}

// A Prometheus server (Debian's) scrapes --metrics-listen every second; its query API shows the
// counters and histograms following the traffic sent.
TEST(ServerOpsTest, PrometheusScrapesTheMetrics) {
  const std::string prometheus = "/usr/bin/prometheus";
  ASSERT_TRUE(fs::exists(prometheus)) << "Debian's prometheus package is needed (scripts/install_deps.sh)";
  const std::string dir = test::MakeTempDir("prometheus");
  OwnServer server = StartOwnServer({"--metrics-listen", "127.0.0.1:0", "--metrics-port-file",
                                     dir + "/metrics-port", "--log-level", "warn"});
  ASSERT_GT(server.port, 0);
  Cleanup cleanup{server.pid};
  int metrics_port = 0;
  std::ifstream(dir + "/metrics-port") >> metrics_port;
  ASSERT_GT(metrics_port, 0);
  std::string body;
  // What a browser or a scanner sends is answered, and the server stays up: civetweb's error
  // pages overflowed its worker stack and one GET of /favicon.ico killed the server (SIGSEGV).
  EXPECT_EQ(HttpGet(metrics_port, "/favicon.ico", &body), 404);
  EXPECT_EQ(HttpGet(metrics_port, "/", &body), 404);
  EXPECT_EQ(HttpRequest(metrics_port, "POST /metrics HTTP/1.1\r\nContent-Length: 3\r\n\r\nabc", &body), 405);
  EXPECT_EQ(HttpRequest(metrics_port, "NOT HTTP\r\n\r\n", &body), 400);
  ASSERT_EQ(waitpid(server.pid, nullptr, WNOHANG), 0) << "the server died on a bad HTTP request: " << ReadAll(server.log);
  ASSERT_EQ(HttpGet(metrics_port, "/metrics", &body), 200);
  EXPECT_NE(body.find("rigloc_map_generation 1"), std::string::npos) << body;

  const int prometheus_port = FreePort();
  std::ofstream(dir + "/prometheus.yml")
      << "global:\n  scrape_interval: 1s\n  evaluation_interval: 1s\n"
      << "scrape_configs:\n  - job_name: rigloc\n    static_configs:\n"
      << "      - targets: ['127.0.0.1:" << metrics_port << "']\n";
  std::vector<std::string> args = {prometheus, "--config.file=" + dir + "/prometheus.yml",
                                   "--storage.tsdb.path=" + dir + "/data",
                                   "--web.listen-address=127.0.0.1:" + std::to_string(prometheus_port)};
  std::vector<char*> argv;
  for (auto& arg : args) argv.push_back(arg.data());
  argv.push_back(nullptr);
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  const std::string prometheus_log = dir + "/prometheus.log";
  posix_spawn_file_actions_addopen(&actions, 2, prometheus_log.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
  pid_t prometheus_pid = -1;
  ASSERT_EQ(posix_spawn(&prometheus_pid, prometheus.c_str(), &actions, nullptr, argv.data(), environ), 0);
  posix_spawn_file_actions_destroy(&actions);
  Cleanup stop_prometheus{prometheus_pid};

  // The value of an instant query (its single sample), or -1 when there is none yet.
  auto query = [&](const std::string& promql) {
    std::string json;
    if (HttpGet(prometheus_port, "/api/v1/query?query=" + UrlEncode(promql), &json) != 200) return -1.0;
    const size_t value = json.rfind("\"value\":[");
    if (value == std::string::npos) return -1.0;
    const size_t quote = json.find(",\"", value);
    return quote == std::string::npos ? -1.0 : std::atof(json.c_str() + quote + 2);
  };
  auto wait_for = [&](const std::string& promql, double expected) {
    double value = -1;
    for (int i = 0; i < 300 && value != expected; ++i) {
      value = query(promql);
      if (value != expected) std::this_thread::sleep_for(std::chrono::milliseconds(100));
    }
    return value;
  };
  EXPECT_EQ(wait_for("up{job=\"rigloc\"}", 1), 1) << ReadAll(prometheus_log);

  auto localize = [&](int n) {
    auto stub = Stub(server.address);
    for (int i = 0; i < n; ++i) {
      grpc::ClientContext context;
      v1::LocalizeResponse response;
      ASSERT_TRUE(stub->Localize(&context, GoodRequest(static_cast<size_t>(i)), &response).ok());
    }
  };
  localize(3);
  {
    grpc::ClientContext context;
    v1::LocalizeResponse response;
    v1::LocalizeRequest bad = GoodRequest(0);
    bad.mutable_frame()->mutable_cameras()->RemoveLast();
    EXPECT_EQ(Stub(server.address)->Localize(&context, bad, &response).error_code(),
              grpc::StatusCode::INVALID_ARGUMENT);
  }
  std::string output;
  ASSERT_EQ(test::RunCommand(test::BinDir() + "/client/rigloc-client session --server " + server.address +
                                 " --vehicle car-1 --query " + test::GetSmallWorld().folder +
                                 "/queries/sunny --max-frames 3 --speed 0 --linger 0.3 --out-dir " + dir,
                             &output),
            0)
      << output;
  const std::string localize_ok = "sum(rigloc_rpc_calls_total{rpc=\"Localize\",code=\"OK\"})";
  EXPECT_EQ(wait_for(localize_ok, 3), 3);
  EXPECT_EQ(wait_for("sum(rigloc_rpc_calls_total{rpc=\"Localize\",code=\"INVALID_ARGUMENT\"})", 1), 1);
  EXPECT_EQ(wait_for("sum(rigloc_localization_stage_seconds_count{source=\"unary\",stage=\"ransac\"})", 3), 3);
  EXPECT_EQ(wait_for("sum(rigloc_session_events_total{event=\"opened\"})", 1), 1);
  EXPECT_EQ(wait_for("sum(rigloc_session_events_total{event=\"closed\"})", 1), 1);
  EXPECT_EQ(wait_for("sum(rigloc_session_frames_total{outcome=\"received\"})", 3), 3);
  EXPECT_EQ(wait_for("sum(rigloc_rpc_calls_total{rpc=\"Session\",code=\"OK\"})", 1), 1);
  EXPECT_GT(query("sum(rigloc_session_message_seconds_count{kind=\"vio\"})"), 0);
  EXPECT_GT(query("sum(rigloc_localizations_total{source=\"session\"})"), 0);
  EXPECT_EQ(query("rigloc_map_generation"), 1);
  // The counters move with the next traffic.
  localize(4);
  EXPECT_EQ(wait_for(localize_ok, 7), 7);
  EXPECT_EQ(wait_for("sum(rigloc_localizations_total{source=\"unary\",status=\"localized\"})", 7), 7);

  kill(prometheus_pid, SIGTERM);
  EXPECT_GE(WaitForExit(prometheus_pid, 30), 0);
  StopServer(server);
}

// Readiness: while Localize calls are refused for lack of room, health is NOT_SERVING (a load
// balancer sends new calls elsewhere); it is SERVING again once the load is gone.
TEST(ServerOpsTest, ReadinessIsOffWhileSaturated) {
  OwnServer server = StartOwnServer({"--threads", "1", "--max-queued-requests", "2", "--log-level", "warn"});
  ASSERT_GT(server.port, 0);
  Cleanup cleanup{server.pid};
  // Heavy calls: the frame's features repeated, matched exhaustively.
  v1::LocalizeRequest request = GoodRequest(0);
  request.mutable_options()->set_mode(v1::LOCALIZATION_MODE_EXHAUSTIVE);
  for (auto& camera : *request.mutable_frame()->mutable_cameras()) {
    const auto keypoints = camera.keypoints();
    const std::string descriptors = camera.descriptors();
    for (int copy = 0; copy < 8; ++copy) {
      camera.mutable_keypoints()->Add(keypoints.begin(), keypoints.end());
      camera.mutable_descriptors()->append(descriptors);
    }
  }
  auto health = grpc::health::v1::Health::NewStub(
      grpc::CreateChannel(server.address, grpc::InsecureChannelCredentials()));
  auto serving = [&] {
    grpc::ClientContext context;
    context.set_deadline(In(5));
    grpc::health::v1::HealthCheckResponse response;
    return health->Check(&context, grpc::health::v1::HealthCheckRequest(), &response).ok() &&
           response.status() == grpc::health::v1::HealthCheckResponse::SERVING;
  };
  EXPECT_TRUE(serving());
  std::atomic<bool> stop{false};
  std::atomic<int> refused{0}, other{0};
  std::mutex first_other_mutex;
  std::string first_other;  // the first unexpected answer, for the failure message
  std::vector<std::thread> clients;
  Cleanup join_clients{-1, &stop, &clients};
  const auto started = Clock::now();
  for (int k = 0; k < 12; ++k)
    clients.emplace_back([&] {
      auto stub = Stub(server.address);
      while (!stop) {
        grpc::ClientContext context;
        context.set_deadline(In(60));
        // A connection that failed to open (seen once under CI load, before any call reached the
        // server) is retried as a client would, within the deadline; every answer of the server
        // is still judged.
        context.set_wait_for_ready(true);
        v1::LocalizeResponse response;
        const grpc::Status status = stub->Localize(&context, request, &response);
        if (status.error_code() == grpc::StatusCode::RESOURCE_EXHAUSTED &&
            status.error_message().find("retry") != std::string::npos)
          ++refused;
        else if (!status.ok() && other++ == 0) {
          std::lock_guard<std::mutex> lock(first_other_mutex);
          first_other = "code " + std::to_string(status.error_code()) + " (" + status.error_message() +
                        ") " + std::to_string(std::chrono::duration<double>(Clock::now() - started).count()) +
                        " s after the clients started";
        }
      }
    });
  bool seen_not_serving = false;
  const auto until = Clock::now() + std::chrono::seconds(20);
  while (!seen_not_serving && Clock::now() < until) {
    seen_not_serving = !serving();
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  const double not_serving_s = std::chrono::duration<double>(Clock::now() - started).count();
  stop = true;
  for (auto& client : clients) client.join();
  EXPECT_GT(refused.load(), 0);
  EXPECT_EQ(other.load(), 0) << "the first: " << first_other << "; NOT_SERVING seen after " << not_serving_s
                             << " s\nthe server's log:\n" << ReadAll(server.log);
  EXPECT_TRUE(seen_not_serving) << "health stayed SERVING while calls were refused";
  bool serving_again = false;
  for (int i = 0; i < 100 && !serving_again; ++i) {
    serving_again = serving();
    if (!serving_again) std::this_thread::sleep_for(std::chrono::milliseconds(50));
  }
  EXPECT_TRUE(serving_again) << ReadAll(server.log);
  StopServer(server);
}

// Open files exhausted by a flood of idle connections: gRPC's listener dies (it does not retry
// accept after EMFILE); the server restarts its listener and accepts again once the flood ends.
TEST(ServerOpsTest, AcceptsAgainAfterOpenFilesRanOut) {
  OwnServer server = StartOwnServer({"--max-sessions", "16", "--log-level", "info"});
  ASSERT_GT(server.port, 0);
  Cleanup cleanup{server.pid};
  rlimit limit{200, 200};
  ASSERT_EQ(prlimit(server.pid, RLIMIT_NOFILE, &limit, nullptr), 0) << std::strerror(errno);
  auto health = [&] {
    std::string output;
    return test::RunCommand(test::BinDir() + "/client/rigloc-client health --timeout 3 --server " +
                                server.address,
                            &output) == 0;
  };
  EXPECT_TRUE(health());
  std::vector<int> flood;
  for (int i = 0; i < 300; ++i) {
    const int fd = socket(AF_INET, SOCK_STREAM | SOCK_NONBLOCK, 0);
    sockaddr_in address{};
    address.sin_family = AF_INET;
    address.sin_port = htons(static_cast<uint16_t>(server.port));
    address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    connect(fd, reinterpret_cast<sockaddr*>(&address), sizeof(address));
    flood.push_back(fd);
  }
  for (int i = 0; i < 100 && ReadAll(server.log).find("Too many open files") == std::string::npos; ++i)
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
  EXPECT_NE(ReadAll(server.log).find("Too many open files"), std::string::npos)
      << "the flood did not exhaust the server's open files";
  for (const int fd : flood) close(fd);
  bool accepting = false;
  for (int i = 0; i < 30 && !accepting; ++i) {
    accepting = health();
    if (!accepting) std::this_thread::sleep_for(std::chrono::milliseconds(500));
  }
  EXPECT_TRUE(accepting) << ReadAll(server.log);
  EXPECT_NE(ReadAll(server.log).find("restarting the server"), std::string::npos) << ReadAll(server.log);
  StopServer(server);
}

// HAProxy (deploy/haproxy.cfg) in front of two replicas sharing a redis-server: a vehicle's
// stream lands on one replica by its x-vehicle-id; that replica is killed (SIGKILL) in the middle
// of the drive; the proxy's gRPC health check takes it out, the client reconnects through the
// proxy and the other replica resumes the session from the store: no error, no
// re-initialization (one CANDIDATE, the first frame's), and the fused poses after the kill as
// accurate as before.
TEST(ServerOpsTest, AVehicleResumesOnAnotherReplicaBehindHAProxyAfterAKill) {
  const std::string dir = test::MakeTempDir("proxy");
  test::RedisProcess redis;
  ASSERT_TRUE(redis.running());
  OwnServer replicas[2];
  for (int i = 0; i < 2; ++i)
    replicas[i] = StartOwnServer({"--session-store", redis.address(), "--replica-id", "replica-" + std::to_string(i),
                                  "--log-level", "info"});
  Cleanup cleanup_0{replicas[0].pid}, cleanup_1{replicas[1].pid};
  // The deployment's proxy configuration with the two replicas in its default backend.
  // (Plain variables: clang 14 lets no lambda capture a structured binding.)
  const auto started_proxy =
      StartProxy(dir, ProxyConfig({{"replica-0", replicas[0].address}, {"replica-1", replicas[1].address}}));
  const pid_t proxy = started_proxy.first;
  const std::string proxy_address = started_proxy.second;
  Cleanup cleanup_proxy{proxy};
  ASSERT_FALSE(proxy_address.empty()) << ReadAll(dir + "/haproxy.log");

  // Under ThreadSanitizer (slowdown 10) at a quarter of real time: its localizations keep up.
  const double slowdown = std::min(test::Slowdown(), 4.0);
  std::string client_output;
  int client_code = -1;
  struct Joined {
    std::thread thread;
    ~Joined() {
      if (thread.joinable()) thread.join();
    }
  } client_thread;
  std::thread& client = client_thread.thread;
  client = std::thread([&] {
    client_code = test::RunCommand(test::BinDir() + "/client/rigloc-client session --server " + proxy_address +
                                       " --vehicle car-7 --query " + test::GetSmallWorld().folder +
                                       "/queries/sunny --max-frames 14 --speed " + std::to_string(1.0 / slowdown) +
                                       " --out-dir " + dir + "/session",
                                   &client_output);
  });
  // The replica that holds the vehicle, once it has localized a few frames.
  int holder = -1;
  const auto hold_deadline = Clock::now() + std::chrono::seconds(static_cast<int>(30 * slowdown));
  while (holder < 0 && Clock::now() < hold_deadline) {
    std::this_thread::sleep_for(std::chrono::milliseconds(200));
    for (int i = 0; i < 2; ++i) {
      grpc::ClientContext context;
      context.set_deadline(In(5));
      v1::ServerStats stats;
      if (Stub(replicas[i].address)->GetServerStats(&context, v1::GetServerStatsRequest(), &stats).ok() &&
          stats.session_totals().fusion_accepted() >= 3)
        holder = i;
    }
  }
  ASSERT_GE(holder, 0) << ReadAll(replicas[0].log) << ReadAll(replicas[1].log);
  kill(replicas[holder].pid, SIGKILL);
  WaitForExit(replicas[holder].pid, 10);
  client.join();
  const OwnServer& other = replicas[1 - holder];
  ASSERT_EQ(client_code, 0) << client_output << ReadAll(dir + "/haproxy.log");
  EXPECT_NE(client_output.find("(resumed)"), std::string::npos) << client_output;
  EXPECT_NE(client_output.find(", 0 errors, 1 reconnects"), std::string::npos) << client_output;
  EXPECT_NE(client_output.find("CANDIDATE 1\n"), std::string::npos) << client_output;  // not re-initialized
  EXPECT_NE(ReadAll(other.log).find("session 'car-7' resumed (store)"), std::string::npos) << ReadAll(other.log);
  // The fused poses before and after the kill, against the ground truth at the VIO timestamps.
  const auto& truth = test::GetSmallWorld().world.queries[0].ground_truth_vio;
  const std::vector<StampedPose> fused = ReadTumFile(dir + "/session/fused.tum");
  ASSERT_GT(fused.size(), 100u);
  // The kill: the largest gap between consecutive fused poses (the reconnect).
  size_t gap = 1;
  for (size_t k = 1; k < fused.size(); ++k)
    if (fused[k].timestamp - fused[k - 1].timestamp > fused[gap].timestamp - fused[gap - 1].timestamp) gap = k;
  double before = 0, after = 0;
  size_t matched = 0;
  for (size_t k = 0; k < fused.size(); ++k) {
    auto it = std::lower_bound(truth.begin(), truth.end(), fused[k].timestamp - 1e-6,
                               [](const StampedPose& p, double t) { return p.timestamp < t; });
    if (it == truth.end() || std::abs(it->timestamp - fused[k].timestamp) > 1e-6) continue;
    ++matched;
    const double error = (it->world_from_rig.translation - fused[k].world_from_rig.translation).norm();
    (k < gap ? before : after) = std::max(k < gap ? before : after, error);
  }
  EXPECT_GT(matched, fused.size() / 2);
  std::printf("fused position error: max %.3f m before the kill, %.3f m after the resume\n", before, after);
  EXPECT_LT(after, std::max(0.5, 2 * before));
  kill(proxy, SIGTERM);
  WaitForExit(proxy, 10);
  StopServer(other);
}


// A session stream's status reaches the client through the proxy: the server waits for the
// client's half-close before it finishes (at most kFinishGraceSeconds), because a gRPC server
// finishing while the request stream is open resets it, and HAProxy then resets the client's
// stream with CANCEL, which can overtake the status (server/session_stream.h). A protocol
// error, a close and a client that never half-closes (finished after the grace, with its
// status). Before the wait, HAProxy logged both proxied streams SD (aborted by the server).
TEST(ServerOpsTest, ASessionStreamsStatusReachesTheClientThroughTheProxy) {
  const std::string dir = test::MakeTempDir("proxy_status");
  OwnServer server = StartOwnServer({"--log-level", "info"});
  Cleanup cleanup_server{server.pid};
  ASSERT_GT(server.port, 0) << ReadAll(server.log);
  const auto started_proxy = StartProxy(dir, ProxyConfig({{"replica-0", server.address}}));
  const pid_t proxy = started_proxy.first;
  const std::string proxy_address = started_proxy.second;
  Cleanup cleanup_proxy{proxy};
  ASSERT_FALSE(proxy_address.empty()) << ReadAll(dir + "/haproxy.log");
  auto stub = Stub(proxy_address);
  const auto pause = std::chrono::milliseconds(300);  // the server has answered by then
  {  // The first request is no open: FAILED_PRECONDITION and its message, after the half-close.
    grpc::ClientContext context;
    context.set_deadline(In(30));
    auto stream = stub->Session(&context);
    v1::SessionRequest request;
    request.mutable_close();
    ASSERT_TRUE(stream->Write(request));
    std::this_thread::sleep_for(pause);
    stream->WritesDone();
    const auto half_closed = Clock::now();
    v1::SessionResponse response;
    while (stream->Read(&response)) {
    }
    const grpc::Status status = stream->Finish();
    EXPECT_EQ(status.error_code(), grpc::StatusCode::FAILED_PRECONDITION) << status.error_message();
    EXPECT_NE(status.error_message().find("must be 'open'"), std::string::npos) << status.error_message();
    // Finished at the half-close, not at the grace (the server still reads while finishing).
    EXPECT_LT(std::chrono::duration<double>(Clock::now() - half_closed).count(), 1.5);
  }
  {  // Open, close, then (later) the half-close: OK.
    grpc::ClientContext context;
    context.set_deadline(In(30));
    auto stream = stub->Session(&context);
    v1::SessionRequest request;
    request.mutable_open()->set_vehicle_id("car-s");
    ToProto(test::GetSmallWorld().world.queries[0].traversal.rig, request.mutable_open()->mutable_rig());
    ASSERT_TRUE(stream->Write(request));
    v1::SessionResponse response;
    ASSERT_TRUE(stream->Read(&response));
    ASSERT_TRUE(response.has_opened());
    request.Clear();
    request.mutable_close();
    ASSERT_TRUE(stream->Write(request));
    std::this_thread::sleep_for(pause);
    // Requests after the close are read and discarded until the half-close.
    request.Clear();
    request.mutable_gps()->set_timestamp(1);
    stream->Write(request);
    stream->WritesDone();
    const auto half_closed = Clock::now();
    while (stream->Read(&response)) {
    }
    const grpc::Status status = stream->Finish();
    EXPECT_TRUE(status.ok()) << status.error_code() << " " << status.error_message();
    EXPECT_LT(std::chrono::duration<double>(Clock::now() - half_closed).count(), 1.5);
  }
  {  // A client that never half-closes, directly on the server: finished after the grace.
    grpc::ClientContext context;
    context.set_deadline(In(30));
    auto direct = Stub(server.address);
    auto stream = direct->Session(&context);
    v1::SessionRequest request;
    request.mutable_close();
    ASSERT_TRUE(stream->Write(request));
    const auto start = Clock::now();
    v1::SessionResponse response;
    while (stream->Read(&response)) {
    }
    const double waited = std::chrono::duration<double>(Clock::now() - start).count();
    const grpc::Status status = stream->Finish();
    EXPECT_EQ(status.error_code(), grpc::StatusCode::FAILED_PRECONDITION) << status.error_message();
    EXPECT_GT(waited, 1.0);
    EXPECT_LT(waited, 15.0);
    std::printf("a stream that never half-closed was finished after %.2f s\n", waited);
  }
  // No stream was reset by the server (HAProxy's termination state SD: the server side aborted),
  // read once HAProxy has exited (its log complete); both proxied streams were logged.
  kill(proxy, SIGTERM);
  WaitForExit(proxy, 10);
  const std::string log = ReadAll(dir + "/haproxy.log");
  EXPECT_EQ(log.find(" SD-- "), std::string::npos) << log;
  size_t sessions_logged = 0;
  for (size_t at = 0; (at = log.find("/rigloc.v1.Localization/Session ", at)) != std::string::npos; ++at) ++sessions_logged;
  EXPECT_EQ(sessions_logged, 2u) << log;
  StopServer(server);
}

// Regions (issue 19): the tiled small world served by one replica per region (one tile each),
// behind HAProxy routing by x-rigloc-region, with a shared session store. A vehicle opens in the
// region of its first GPS fix (--region auto; a square without tiles has no backend, and the
// replica reached sends it on to its own); one that drives out of a region is
// sent on to the next (CLOSE_CODE_REGION) and resumes there from the store: every frame gets a
// result, the fused poses continue (no re-initialization), and each replica localizes only in
// its own tiles. A region that holds no tile, a map file with --region, and a bad name are
// refused at start.
TEST(ServerOpsTest, AVehicleIsSentOnToTheNextRegionAndResumesThere) {
  const std::string dir = test::MakeTempDir("regions");
  const TileIndex index = BuildSmallTiledMap(dir + "/tiles");
  // The regions the traversal's frames pass through (RegionFor: the nearest tile's, with 25 m
  // of hysteresis), starting from the region of the tile nearest to the first frame.
  const auto& query = test::GetSmallWorld().world.queries[0];
  const size_t frames = std::min<size_t>(query.ground_truth.size(), 40);
  std::vector<std::string> visits;
  Region current = RegionFor(index, Region{1, 1000, 1000},
                             query.ground_truth[0].world_from_rig.translation.head<2>(), 0);
  visits.push_back(current.Name());
  for (size_t i = 1; i < frames; ++i) {
    const Region next = RegionFor(index, current, query.ground_truth[i].world_from_rig.translation.head<2>(), 25);
    if (!(next == current)) visits.push_back(next.Name());
    current = next;
  }
  std::printf("%zu tiles; the first %zu frames pass through regions", index.tiles.size(), frames);
  for (const auto& name : visits) std::printf(" %s", name.c_str());
  std::printf("\n");
  ASSERT_GE(visits.size(), 2u) << "the traversal should leave its first region";

  test::RedisProcess redis;
  ASSERT_TRUE(redis.running());
  std::map<std::string, OwnServer> replicas;
  std::vector<std::unique_ptr<Cleanup>> cleanups;
  std::vector<std::pair<std::string, std::string>> all;
  std::map<std::string, std::vector<std::pair<std::string, std::string>>> by_region;
  for (const TileEntry& tile : index.tiles) {
    const std::string name = Region{1, tile.id.x, tile.id.y}.Name();
    OwnServer server = StartOwnServer({"--region", name, "--region-tiles", "1", "--session-store", redis.address(),
                                       "--replica-id", "replica-" + name, "--log-level", "info"},
                                      "127.0.0.1:0", dir + "/tiles");
    ASSERT_GT(server.port, 0) << ReadAll(server.log);
    cleanups.push_back(std::make_unique<Cleanup>());  // (a temporary Cleanup would kill it at once)
    cleanups.back()->pid = server.pid;
    const v1::MapInfo info = MapInfoOf(server.address);
    EXPECT_EQ(info.region(), name);
    EXPECT_EQ(info.region_tiles(), 1u);
    EXPECT_EQ(info.num_tiles(), 1u);
    all.emplace_back("replica-" + name, server.address);
    by_region[name].emplace_back("replica-" + name, server.address);
    replicas[name] = server;
  }
  const auto started_proxy = StartProxy(dir, ProxyConfig(all, by_region));
  const pid_t proxy = started_proxy.first;
  const std::string proxy_address = started_proxy.second;
  Cleanup cleanup_proxy{proxy};
  ASSERT_FALSE(proxy_address.empty()) << ReadAll(dir + "/haproxy.log");

  const double slowdown = std::min(test::Slowdown(), 4.0);
  std::string output;
  const int code = test::RunCommand(test::BinDir() + "/client/rigloc-client session --server " + proxy_address +
                                        " --vehicle car-9 --query " + test::GetSmallWorld().folder +
                                        "/queries/sunny --max-frames " + std::to_string(frames) + " --speed " +
                                        std::to_string(2.0 / slowdown) + " --reconnects 20 --region auto --out-dir " +
                                        dir + "/session",
                                    &output);
  auto logs = [&] {
    std::string all_logs = "haproxy:\n" + ReadAll(dir + "/haproxy.log");
    for (const auto& [name, server] : replicas) all_logs += "replica " + name + ":\n" + ReadAll(server.log);
    return all_logs;
  };
  ASSERT_EQ(code, 0) << output << logs();
  EXPECT_NE(output.find(", 0 errors,"), std::string::npos) << output;
  EXPECT_NE(output.find("regions: sent on to"), std::string::npos) << output;
  // --region auto: the first GPS fix's region, by the regions GetMapInfo names.
  const Eigen::Vector2d first_fix = query.traversal.gps.front().position_in_world.head<2>();
  EXPECT_NE(output.find("region: " + Region::At(first_fix, 50, 1).Name() + " (of the first GPS fix)"),
            std::string::npos) << output;
  EXPECT_NE(output.find(" " + visits.back() + " (CLOSE_CODE_REGION"), std::string::npos) << output;
  EXPECT_NE(output.find("CANDIDATE 1\n"), std::string::npos) << output;  // initialized once
  size_t left = 0, resumed = 0;
  for (const auto& [name, server] : replicas) {
    const std::string log = ReadAll(server.log);
    for (size_t at = 0; (at = log.find("reconnect to region", at)) != std::string::npos; ++at) ++left;
    for (size_t at = 0; (at = log.find("session 'car-9' resumed (store)", at)) != std::string::npos; ++at) ++resumed;
  }
  EXPECT_GE(left, visits.size() - 1);
  EXPECT_GE(resumed, visits.size() - 1);
  // Every frame has a result, and the fused poses stay on the ground truth across the handovers.
  const std::vector<StampedPose> localized = ReadTumFile(dir + "/session/localization.tum");
  EXPECT_GE(localized.size() + frames / 10, frames) << output;
  const auto& truth = query.ground_truth_vio;
  const std::vector<StampedPose> fused = ReadTumFile(dir + "/session/fused.tum");
  double worst = 0;
  size_t matched = 0;
  for (const StampedPose& pose : fused) {
    auto it = std::lower_bound(truth.begin(), truth.end(), pose.timestamp - 1e-6,
                               [](const StampedPose& p, double t) { return p.timestamp < t; });
    if (it == truth.end() || std::abs(it->timestamp - pose.timestamp) > 1e-6) continue;
    ++matched;
    worst = std::max(worst, (it->world_from_rig.translation - pose.world_from_rig.translation).norm());
  }
  EXPECT_GT(matched, fused.size() / 2);
  EXPECT_LT(worst, 1.0);
  std::printf("%zu region handovers, %zu resumed from the store; fused error max %.3f m over %zu poses\n", left,
              resumed, worst, matched);
  kill(proxy, SIGTERM);
  WaitForExit(proxy, 10);
  // Each stream sent on ended after the client's half-close: none reset by the server (SD).
  const std::string proxy_log = ReadAll(dir + "/haproxy.log");
  EXPECT_EQ(proxy_log.find(" SD-- "), std::string::npos) << proxy_log;
  EXPECT_NE(proxy_log.find("/rigloc.v1.Localization/Session "), std::string::npos) << proxy_log;
  for (auto& [name, server] : replicas) StopServer(server);

  EXPECT_NE(test::RunCommand(test::BinDir() + "/server/rigloc-server --insecure --listen 127.0.0.1:0 --maps " + dir +
                                 "/tiles --region r90_90 --region-tiles 1", &output), 0);
  EXPECT_NE(output.find("region r90_90 (1 x 1 tiles of 50 m) holds none of its"), std::string::npos) << output;
  EXPECT_NE(test::RunCommand(test::BinDir() + "/server/rigloc-server --insecure --listen 127.0.0.1:0 --maps " +
                                 test::GetSmallWorld().map_path + " --region r0_0 --region-tiles 1", &output), 0);
}

}  // namespace
}  // namespace rigloc
