// Every executable: --help works, bad flags and bad files give a one-line error and a non-zero exit.
#include <gtest/gtest.h>

#include "core/eval/evaluation.h"
#include "core/io/binary_io.h"

#include <filesystem>
#include <fstream>

#include "tests/test_support.h"
#include "tests/test_world.h"

namespace rigloc {
namespace {

struct CliCase {
  std::string command;   // relative to the build folder
  int expected_exit;
  std::string fragment;  // expected in the output
};

void ExpectCli(const CliCase& c) {
  std::string output;
  const int code = test::RunCommand(test::BinDir() + "/" + c.command, &output);
  EXPECT_EQ(code, c.expected_exit) << c.command << "\n" << output;
  EXPECT_NE(output.find(c.fragment), std::string::npos)
      << c.command << ": output lacks '" << c.fragment << "':\n" << output;
  if (c.expected_exit != 0) {
    // One line: the error, nothing else (no stack of messages).
    EXPECT_EQ(std::count(output.begin(), output.end(), '\n'), 1) << output;
  }
}

TEST(CliTest, HelpForEveryExecutable) {
  ExpectCli({"tools/rigloc/rigloc --help", 0, "Commands:"});
  ExpectCli({"tools/rigloc/rigloc map --help", 0, "colmap"});
  ExpectCli({"tools/rigloc/rigloc map bogus", 2, "unknown command 'map bogus' (map build, map colmap, map info)"});
  ExpectCli({"tools/rigloc/rigloc map", 2, "'rigloc map' needs a command: map build"});
  ExpectCli({"tools/rigloc/rigloc sim --help", 0, "--length"});
  ExpectCli({"tools/rigloc/rigloc map build --help", 0, "--database"});
  ExpectCli({"server/rigloc-server --help", 0, "--listen"});
  ExpectCli({"client/rigloc-client --help", 0, "replay"});
  ExpectCli({"client/rigloc-client replay --help", 0, "--out-poses"});
}

TEST(CliTest, BadFlagsGiveOneLineErrors) {
  ExpectCli({"tools/rigloc/rigloc frobnicate", 2, "unknown command 'frobnicate'"});
  ExpectCli({"tools/rigloc/rigloc sim --out /tmp/x --bogus 1", 2, "unknown flag --bogus"});
  ExpectCli({"tools/rigloc/rigloc sim --out /tmp/x --length ten", 2, "flag --length"});
  ExpectCli({"tools/rigloc/rigloc sim --out /tmp/x --length 5", 2, "loop_length = 5"});
  ExpectCli({"tools/rigloc/rigloc sim --out /tmp/x --camera-model FOV", 2, "camera_model = FOV"});
  ExpectCli({"tools/rigloc/rigloc sim --out /tmp/x --conditions rainy", 2, "condition 'rainy'"});
  ExpectCli({"tools/rigloc/rigloc map build --model /nonexistent --database /nonexistent.db --out /tmp/m.rlm",
             2, "/nonexistent"});
  ExpectCli({"tools/rigloc/rigloc map info", 2, "flag --map is required"});
  ExpectCli({"server/rigloc-server", 2, "flag --map (a map file) or --maps (a tile directory) is required"});
  ExpectCli({"server/rigloc-server --map a.rlm --maps tiles --insecure", 2, "flags --map and --maps exclude each other"});
  ExpectCli({"tools/rigloc/rigloc sim --out /tmp/x --city 3x3", 2, "3 x 3 blocks", });
  ExpectCli({"tools/rigloc/rigloc sim --out /tmp/x --city big", 2, "flag --city 'big' is not NXxNY"});
  ExpectCli({"tools/rigloc/rigloc sim --out /tmp/x --city 2x2 --block-size 10", 2, "block size 10"});
  ExpectCli({"tools/rigloc/rigloc sim --out /tmp/x --query-length -3", 2, "query_length"});
  ExpectCli({"tools/rigloc/rigloc map build --model m --database d --out o --tile-size -5", 2, "tile size -5"});
  ExpectCli({"tools/rigloc/rigloc map build --model m --database d --out o --tile-size 100 --tile-margin 500", 2,
             "tile margin 500"});
  ExpectCli({"tools/rigloc/rigloc map build --model m --database d --out o --tile-size 500 --tile-codebooks mine", 2,
             "flag --tile-codebooks: 'mine' is neither shared nor own"});
  ExpectCli({"server/rigloc-server --maps /tmp --insecure --tile-loading eager", 2,
             "flag --tile-loading: 'eager' is not a way to read tiles"});
  ExpectCli({"bench/rigloc-scale-bench --cities 2x2 --plot /nonexistent/plot", 2,
             "flag --plot: folder /nonexistent does not exist"});
  ExpectCli({"tools/rigloc/rigloc localize --query y --out-poses a --out-stats b", 2, "give one of --map FILE and --maps DIR"});
  ExpectCli({"tools/rigloc/rigloc localize --maps /nonexistent --query y --out-poses a --out-stats b", 2,
             "/nonexistent"});
  ExpectCli({"server/rigloc-server --map /nonexistent.rlm --insecure", 2, "/nonexistent.rlm: cannot open"});
  ExpectCli({"server/rigloc-server --map x", 2, "TLS is required: give --tls-cert and --tls-key, or --insecure"});
  ExpectCli({"server/rigloc-server --map x --insecure --tls-cert c --tls-key k", 2, "exclude each other"});
  ExpectCli({"server/rigloc-server --map x --tls-cert c", 2, "TLS needs both --tls-cert and --tls-key"});
  ExpectCli({"server/rigloc-server --map x --tls-cert /nonexistent.pem --tls-key k", 2, "/nonexistent.pem: cannot open"});
  ExpectCli({"server/rigloc-server --map x --insecure --tokens /nonexistent.tokens", 2, "/nonexistent.tokens: cannot open"});
  ExpectCli({"client/rigloc-client health --token-file t", 2, "--token-file needs --tls-ca"});
  ExpectCli({"client/rigloc-client health --tls-server-name rigloc.fleet", 2, "--tls-server-name needs --tls-ca"});
  ExpectCli({"client/rigloc-client reload --force maybe", 2, "--force"});
  ExpectCli({"client/rigloc-client health --tls-ca /nonexistent.pem", 2, "/nonexistent.pem: cannot open"});
  ExpectCli({"tools/rigloc/rigloc token new --file /tmp/x.tokens --vehicles car-1 --role admin", 2, "role 'admin' is not vehicle or operator"});
  ExpectCli({"tools/rigloc/rigloc token new --file /tmp/x.tokens --vehicles 'car 1'", 2, "is not a vehicle id"});
  ExpectCli({"server/rigloc-server --map x --threads 0", 2, "--threads"});
  ExpectCli({"server/rigloc-server --map x --insecure --session-store redis://host", 2, "expected redis://HOST:PORT"});
  ExpectCli({"server/rigloc-server --map x --insecure --session-store redis://h:99999", 2, "outside 1..65535"});
  ExpectCli({"server/rigloc-server --map x --insecure --replica-id r1", 2, "--replica-id needs --session-store"});
  ExpectCli({"server/rigloc-server --map x --insecure --session-store h:6379 --replica-id 'a b'", 2, "--replica-id 'a b'"});
  ExpectCli({"server/rigloc-server --map x --insecure --session-store h:6379 --replica-id '$(POD_NAME)'", 2,
             "is a variable nobody expanded"});
  ExpectCli({"server/rigloc-server --map x --insecure --session-store h:6379 --session-store-password-file /nonexistent",
             2, "/nonexistent: cannot be read"});
  ExpectCli({"server/rigloc-server --map x --insecure --session-store h:6379 --session-store-timeout 0", 2,
             "--session-store-timeout"});
  ExpectCli({"server/rigloc-server --map x --insecure --metrics-listen 127.0.0.1:99999", 2,
             "flag --metrics-listen: port '99999' is not within 0..65535"});
  ExpectCli({"server/rigloc-server --map x --insecure --metrics-listen nohost", 2,
             "flag --metrics-listen: 'nohost' is not host:port"});
  ExpectCli({"server/rigloc-server --map x --insecure --health-listen nohost", 2,
             "flag --health-listen: 'nohost' is not host:port"});
  ExpectCli({"server/rigloc-server --map x --insecure --health-file /nonexistent/dir/health", 2,
             "flag --health-file /nonexistent/dir/health: its folder /nonexistent/dir does not exist"});
  ExpectCli({"server/rigloc-server --map x --tls-cert c --tls-key k --health-file /tmp/health", 2,
             "flag --health-file needs --health-listen when the server speaks TLS"});
  ExpectCli({"server/rigloc-server --map x --insecure --region r0_0", 2, "flag --region needs --region-tiles"});
  ExpectCli({"server/rigloc-server --map x --insecure --region-tiles 2", 2, "flag --region-tiles needs --region"});
  ExpectCli({"server/rigloc-server --map x --insecure --region r0_0 --region-tiles 2", 2,
             "x: a region (--region) is a part of a tile directory; this is a map file"});
  ExpectCli({"server/rigloc-server --maps d --insecure --region north --region-tiles 2", 2,
             "flag --region: 'north' is not a region name rX_Y"});
  ExpectCli({"server/rigloc-server --maps d --insecure --region r0_0 --region-tiles 5000", 2,
             "5000 tiles per region side is outside 1..1000"});
  ExpectCli({"client/rigloc-client session --query q --out-dir o --region 'r0 0'", 2, "flag --region 'r0 0': no spaces"});
  ExpectCli({"server/rigloc-health --bogus", 2, "unknown flag --bogus"});
  ExpectCli({"server/rigloc-health --address 127.0.0.1:1 --timeout 0", 2, "flag --timeout: 0 is not positive"});
  ExpectCli({"server/rigloc-health --file ''", 2, "give --address, or --file"});
  ExpectCli({"server/rigloc-health --file /nonexistent/health", 1, "no health address in /nonexistent/health"});
  ExpectCli({"server/rigloc-health --address 127.0.0.1:1 --timeout 1", 1, "127.0.0.1:1: no answer"});
  ExpectCli({"server/rigloc-server --map x --log-level loud", 2, "--log-level"});
  ExpectCli({"server/rigloc-server --map x --mode fast", 2, "mode 'fast' is unknown"});
  ExpectCli({"tools/rigloc/rigloc localize --map x --query y --out-poses a --out-stats b --mode fast",
             2, "mode 'fast' is unknown"});
  ExpectCli({"tools/rigloc/rigloc map build --model m --database d --out o --assignment lsh", 2,
             "flag --assignment: 'lsh'"});
  ExpectCli({"tools/rigloc/rigloc map build --model m --database d --out o --stored-neighbors -5", 2,
             "flag --stored-neighbors: -5 is out of range"});
  ExpectCli({"tools/rigloc/rigloc sim --out /tmp/x --rig-layout octopus", 2, "rig_layout = octopus"});
  {
    // A path the file system refuses (a file where a folder must go): one line, exit 2.
    const std::string file = test::MakeTempDir("cli-fs") + "/a-file";
    std::ofstream(file) << "x";
    ExpectCli({"tools/rigloc/rigloc sim --length 100 --out " + file + "/world", 2,
               "filesystem error"});
  }
  ExpectCli({"bench/rigloc-bench --workload moon", 2, "workload 'moon' is unknown"});
  ExpectCli({"bench/rigloc-bench --modes fast", 2, "mode 'fast' is unknown"});
  ExpectCli({"bench/rigloc-bench --word-threads 0", 2, "word_threads = 0"});
  ExpectCli({"bench/rigloc-bench --batch-size 0", 2, "--batch-size must be >= 1, got 0"});
  ExpectCli({"bench/rigloc-bench --repeats 0", 2, "--repeats must be within 1-99 (traversals per condition), got 0"});
  ExpectCli({"bench/rigloc-fusion-bench --repeats 100", 2, "--repeats must be within 1-99"});
  ExpectCli({"bench/rigloc-fusion-bench --conditions sunny-2 --repeats 2", 2,
             "unknown condition 'sunny-2' for workload onenorth"});
  ExpectCli({"bench/rigloc-fusion-bench --variants bogus", 2, "unknown variant 'bogus'"});
  ExpectCli({"bench/rigloc-fusion-bench --rays-per-node 2", 2, "--rays-per-node must be >= 3, got 2"});
  ExpectCli({"bench/rigloc-fusion-bench --conditions rainy", 2, "unknown condition 'rainy' for workload onenorth"});
  ExpectCli({"bench/rigloc-fusion-bench --workload mars", 2, "workload 'mars' is unknown"});
  ExpectCli({"bench/rigloc-fusion-bench --window-blocks some", 2,
             "--window-blocks must be per-node or per-ray, got 'some'"});
  ExpectCli({"bench/rigloc-fusion-bench --oldest-node drop", 2,
             "--oldest-node must be marginalize or fix, got 'drop'"});
  ExpectCli({"bench/rigloc-fusion-bench --vio-noise 1,x", 2, "flag --vio-noise"});
  ExpectCli({"bench/rigloc-fusion-bench --vio-noise -1", 2, "'-1' is not a factor in [0, 100]"});
  ExpectCli({"bench/rigloc-fusion-bench --vio-floor-per-metre -0.1", 2,
             "vio_sigma_translation_per_metre = -0.1"});
  ExpectCli({"bench/rigloc-fusion-bench --vio-floor-per-second nan", 2, "vio-floor-per-second"});
  ExpectCli({"bench/rigloc-fusion-bench --plot x", 2, "flag --plot needs a --vio-noise sweep"});
  ExpectCli({"bench/rigloc-bench --per-frame /nonexistent/dir/frames.csv", 2,
             "--per-frame: cannot write '/nonexistent/dir/frames.csv'"});
  ExpectCli({"bench/rigloc-bench --local-optimization maybe", 2, "local-optimization"});
  ExpectCli({"bench/rigloc-bench --conditions dusk2", 2, "condition 'dusk2' is unknown"});
  ExpectCli({"bench/rigloc-bench --workload robotcar --conditions sunny", 2,
             "no selected workload has condition 'sunny' (robotcar overcast, robotcar night)"});
  ExpectCli({"bench/rigloc-real-bench --keep-freed-memory maybe", 2, "keep-freed-memory"});
  ExpectCli({"client/rigloc-client teleport", 2, "unknown command 'teleport'"});
  ExpectCli({"client/rigloc-client health --timeout -1", 2, "--timeout"});
  ExpectCli({"client/rigloc-client replay --query /nonexistent --out-poses a --out-stats b", 2,
             "/nonexistent: not a query folder"});
  ExpectCli({"client/rigloc-client health --server 127.0.0.1:1 --timeout 1", 2, "health check"});
  ExpectCli({"client/rigloc-client stats --server 127.0.0.1:1 --timeout 1", 2, "GetServerStats failed"});
  // Sessions, fusion evaluation, real images.
  ExpectCli({"server/rigloc-server --map x --session-threads 0", 2, "threads = 0"});
  ExpectCli({"server/rigloc-server --map x --max-sessions-per-peer 0", 2, "--max-sessions-per-peer must be >= 1"});
  ExpectCli({"server/rigloc-server --map x --session-detached-timeout 0", 2, "detached_timeout_s = 0"});
  ExpectCli({"server/rigloc-server --map x --localization-budget 0", 2, "localization_budget_s = 0"});
  ExpectCli({"server/rigloc-server --map x --drain-timeout 0", 2, "--drain-timeout must be within (0, 3600]"});
  ExpectCli({"server/rigloc-server --map x --max-vio-speed 0", 2, "max_vio_speed_mps = 0"});
  ExpectCli({"server/rigloc-server --map x --max-queued-requests 0", 2, "--max-queued-requests must be >= 1"});
  ExpectCli({"server/rigloc-server --map x --insecure --listen 127.0.0.1:99999", 2, "port '99999' is not within 0..65535"});
  ExpectCli({"server/rigloc-server --map x --insecure --listen nohost", 2, "'nohost' is not host:port"});
  ExpectCli({"server/rigloc-server --map x --keepalive -1", 2, "--keepalive must be within 0..86400"});
  ExpectCli({"server/rigloc-server --map x --log-format xml", 2, "log format 'xml' is not text or json"});
  ExpectCli({"server/rigloc-server --map x --max-connection-idle 0", 2, "--max-connection-idle must be within 1..86400"});
  ExpectCli({"server/rigloc-server --map x --max-inflight-mb 8", 2, "--max-inflight-mb (8) must be at least --max-message-mb (64)"});
  ExpectCli({"server/rigloc-server --map x --insecure --max-sessions 100000000", 2, "open-files limit"});
  ExpectCli({"client/rigloc-client session --query x --out-dir y --reconnects -1", 2, "--reconnects must be within 0..1000"});
  ExpectCli({"server/rigloc-server --map x --max-sessions 0", 2, "--max-sessions"});
  ExpectCli({"server/rigloc-server --map x --session-worker-nice 20", 2, "--session-worker-nice must be within 0-19, got 20"});
  ExpectCli({"server/rigloc-server --map x --session-idle-timeout -1", 2, "idle_timeout_s = -1"});
  ExpectCli({"server/rigloc-server --map x --fusion-window 1", 2, "window_size = 1"});
  ExpectCli({"server/rigloc-server --map x --vio-yaw-bias-walk -0.1", 2, "--vio-yaw-bias-walk must be within 0-10"});
  ExpectCli({"server/rigloc-server --map x --word-threads 0", 2, "word_threads = 0"});
  ExpectCli({"server/rigloc-server --map x --pose-thread maybe", 2, "flag --pose-thread: 'maybe' is not true or false"});
  ExpectCli({"client/rigloc-client session --query q --out-dir o --speed -1", 2, "--speed"});
  ExpectCli({"client/rigloc-client session --out-dir o", 2, "give one of --query (a query traversal) and --images"});
  ExpectCli({"client/rigloc-client session --query q --images i --out-dir o", 2, "give one of --query"});
  ExpectCli({"client/rigloc-client session --images i --out-dir o", 2, "flag --images needs --rig (the calibration) and --vio"});
  ExpectCli({"client/rigloc-client session --images i --rig r --vio v --out-dir o --max-features 0", 2,
             "flags --max-features / --max-image-size"});
  ExpectCli({"client/rigloc-client localize --rig r --images a.jpg --max-image-size 10", 2,
             "flags --max-features / --max-image-size"});
  ExpectCli({"client/rigloc-client session --query q --out-dir o --linger 100", 2, "--linger"});
  ExpectCli({"client/rigloc-client session --query /nonexistent --out-dir o", 2,
             "/nonexistent: not a query folder"});
  ExpectCli({"client/rigloc-client replay --query q --out-poses a --out-stats b --max-frames -3", 2,
             "--max-frames must be >= 0"});
  ExpectCli({"client/rigloc-client load --query q --vehicles 0", 2, "--vehicles: 0 is not within 1..512"});
  ExpectCli({"client/rigloc-client load --query q --vehicles 4,2", 2, "counts must increase, got 2 after 4"});
  ExpectCli({"client/rigloc-client load --query q --vehicles 1,x", 2, "--vehicles: 'x'"});
  ExpectCli({"client/rigloc-client load --query q --vehicles ,", 2, "--vehicles"});
  ExpectCli({"client/rigloc-client load --query q --speed 0", 2, "--speed must be > 0"});
  ExpectCli({"client/rigloc-client load --query q --mode warp", 2, "'warp' is not a known mode"});
  ExpectCli({"client/rigloc-client load --query /nonexistent", 2, "/nonexistent: not a query folder"});
  ExpectCli({"client/rigloc-client load --query q --plot /nonexistent/load", 2,
             "flag --plot: folder /nonexistent does not exist"});
  ExpectCli({"tools/rigloc/rigloc query", 2, "'rigloc query' needs a command: query colmap"});
  ExpectCli({"tools/rigloc/rigloc map colmap --model m --images i --work w --out o --max-image-size 5",
             2, "max_image_size = 5"});
}

// The kernel cap is an environment variable: a value that names no kernel is reported, not
// silently taken as "no cap", and the program goes on.
TEST(CliTest, UnknownSimdCapIsReported) {
  std::string output;
  const int code = test::RunCommand(
      "RIGLOC_SIMD=avx9 " + test::BinDir() + "/tools/rigloc/rigloc map info --map /nonexistent.rlm", &output);
  EXPECT_EQ(code, 2) << output;
  EXPECT_NE(output.find("RIGLOC_SIMD='avx9' is not one of avx2, sse2, portable; ignored"), std::string::npos) << output;
  EXPECT_NE(output.find("/nonexistent.rlm"), std::string::npos) << output;
}

// `rigloc token new` prints a token once and appends only its hash; a malformed tokens file is
// refused (nothing appended) with its line named.
TEST(CliTest, TokenNewAppendsAHashAndPrintsTheTokenOnce) {
  const std::string dir = test::MakeTempDir("token");
  std::string output;
  ASSERT_EQ(test::RunCommand(test::BinDir() + "/tools/rigloc/rigloc token new --file " + dir +
                                 "/tokens --vehicles car-1,car-2 --name fleet-a 2>/dev/null",
                             &output),
            0)
      << output;
  ASSERT_EQ(output.size(), 4u + 64u + 1u) << output;
  EXPECT_EQ(output.compare(0, 4, "rlt_"), 0) << output;
  std::ifstream file(dir + "/tokens");
  std::string line;
  std::getline(file, line);
  EXPECT_EQ(line.compare(0, 7, "sha256:"), 0) << line;
  EXPECT_NE(line.find(" vehicle car-1,car-2 fleet-a"), std::string::npos) << line;
  EXPECT_EQ(line.find(output.substr(4, 16)), std::string::npos) << "the file must not hold the token";
  std::ofstream(dir + "/bad") << "sha256:xyz vehicle car-1\n";
  ExpectCli({"tools/rigloc/rigloc token new --file " + dir + "/bad --vehicles car-3", 2, "bad:1: the first field"});
}

TEST(CliTest, BadFilesGiveOneLineErrors) {
  const std::string dir = test::MakeTempDir("cli");
  std::ofstream(dir + "/junk.rlm") << "junk";
  ExpectCli({"tools/rigloc/rigloc map info --map " + dir + "/junk.rlm", 2, "junk.rlm"});
  ExpectCli({"server/rigloc-server --insecure --map " + dir + "/junk.rlm", 2, "junk.rlm"});
  std::ofstream(dir + "/gt.txt") << "0 0 0 0 0 0 0 1\n";
  std::ofstream(dir + "/est.txt") << "0 0 0\n";
  ExpectCli({"tools/rigloc/rigloc eval --groundtruth " + dir + "/gt.txt --estimate " + dir + "/est.txt",
             2, "est.txt:1"});
  ExpectCli({"tools/rigloc/rigloc eval --groundtruth " + dir + "/gt.txt --estimate " + dir +
                 "/gt.txt --stats " + dir + "/gt.txt",
             2, "header"});
  std::ofstream(dir + "/twice.txt") << "0 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n1 5 0 0 0 0 0 1\n";
  ExpectCli({"tools/rigloc/rigloc eval --groundtruth " + dir + "/twice.txt --estimate " + dir + "/gt.txt",
             2, "twice.txt: two poses at timestamp 1.000000"});
  ExpectCli({"tools/rigloc/rigloc eval --groundtruth " + dir + "/gt.txt --estimate " + dir +
                 "/gt.txt --position flat",
             2, "flag --position: 'flat' is not 3d or ground-plane"});
  // rigloc eval fusion: bad trajectories, VIO files and flags name the file and line.
  const std::string fusion = "tools/rigloc/rigloc eval fusion --groundtruth " + dir + "/gt.txt";
  ExpectCli({fusion + " --fused " + dir + "/est.txt", 2, "est.txt:1"});
  ExpectCli({fusion + " --fused " + dir + "/gt.txt --vio " + dir + "/est.txt", 2, "est.txt:1"});
  ExpectCli({fusion + " --fused " + dir + "/gt.txt --rpe-delta 0", 2, "--rpe-delta"});
  ExpectCli({fusion + " --fused " + dir + "/missing.tum", 2, "missing.tum"});
  {
    // Good files: the table, and the bound of the best causal fusion from the VIO's sigmas and
    // the localizations (60 motions, 3 localizations: every 20).
    std::ofstream truth(dir + "/line.txt"), fused_poses(dir + "/fused.txt"), loc(dir + "/loc.txt"), vio(dir + "/vio.txt");
    for (int i = 0; i <= 60; ++i) {
      const double t = i / 30.0, x = 0.3 * i;
      truth << t << " " << x << " 0 0 0 0 0 1\n";
      fused_poses << t << " " << x + 0.02 << " 0 0 0 0 0 1\n";
      if (i % 20 == 10) loc << t << " " << x << " 0.01 0 0 0 0 1\n";
      if (i > 0) vio << (i - 1) / 30.0 << " " << t << " 0.3 0 0 1 0 0 0 0.005 0.0002\n";
    }
  }
  ExpectCli({"tools/rigloc/rigloc eval fusion --groundtruth " + dir + "/line.txt --fused " + dir +
                 "/fused.txt --localization " + dir + "/loc.txt --vio " + dir + "/vio.txt",
             0, "with localizations of this ATE every 20.0 motions (fused: 0.020 m)"});
  // rigloc localize --prior: one prior per frame, in the GPS file format.
  const auto& small = test::GetSmallWorld();
  std::ofstream(dir + "/one_gps.txt") << "0 0 0 0 90 10 5\n";
  const std::string localize = "tools/rigloc/rigloc localize --map " + small.map_path + " --query " +
                               small.folder + "/queries/sunny --out-poses " + dir +
                               "/p.tum --out-stats " + dir + "/s.csv --prior ";
  ExpectCli({localize + dir + "/one_gps.txt", 2, "has 1 priors for"});
  // rigloc localize --out-covariance, then rigloc eval --covariance: the calibration line and
  // its plot; a covariance file that matches nothing, or is malformed, is named.
  ExpectCli({"tools/rigloc/rigloc localize --map " + small.map_path + " --query " + small.folder +
                 "/queries/sunny --out-poses " + dir + "/p.tum --out-stats " + dir +
                 "/s.csv --out-covariance " + dir + "/p_cov.txt",
             0, "localized"});
  const std::string calibration = "tools/rigloc/rigloc eval --groundtruth " + small.folder +
                                  "/queries/sunny/groundtruth.txt --estimate " + dir + "/p.tum --covariance ";
  ExpectCli({calibration + dir + "/p_cov.txt --name cal --out-dir " + dir + "/eval", 0, "NEES mean"});
  EXPECT_TRUE(std::filesystem::exists(dir + "/eval/cal_calibration.png"));
  EXPECT_TRUE(std::filesystem::exists(dir + "/eval/cal_calibration.svg"));
  std::ofstream(dir + "/empty_cov.txt") << "# nothing\n";
  ExpectCli({calibration + dir + "/empty_cov.txt", 2, "no covariance matches an estimate"});
  ExpectCli({calibration + dir + "/gt.txt", 2, "gt.txt:1: a covariance line has 37 fields"});
  ExpectCli({fusion + " --fused " + dir + "/gt.txt --covariance " + dir + "/empty_cov.txt", 2,
             "no covariance matches a fused pose"});
  ExpectCli({localize + dir + "/gt.txt", 2, "gt.txt:1: expected T X Y Z HEADING_DEG"});
  ExpectCli({localize + small.folder + "/queries/sunny/gps.txt --prior-position-m -1", 2,
             "position_uncertainty"});
  // rigloc-client localize --images: the images must match the rig, and be images.
  {
    std::ofstream pgm(dir + "/tiny.pgm", std::ios::binary);
    pgm << "P5\n16 16\n255\n" << std::string(256, '\x80');
  }
  const std::string client = "client/rigloc-client localize --server 127.0.0.1:1 --timeout 1 --rig " +
                             small.folder + "/queries/sunny/rig.txt --images ";
  ExpectCli({client + dir + "/tiny.pgm", 2, "1 images for a rig of 4 cameras"});
  ExpectCli({client + dir + "/tiny.pgm,,a,b", 2, "an empty file name"});
  ExpectCli({client + dir + "/nope.jpg,a,b,c", 2, "nope.jpg: cannot read the image"});
  std::ofstream(dir + "/garbage.jpg") << "not a JPEG";
  ExpectCli({client + dir + "/garbage.jpg,a,b,c", 2, "garbage.jpg: cannot read the image"});
  const std::string four = dir + "/tiny.pgm," + dir + "/tiny.pgm," + dir + "/tiny.pgm," + dir + "/tiny.pgm";
  ExpectCli({client + four, 2, "16x16 pixels, but camera 0"});
  ExpectCli({client + four + " --max-features 0", 2, "max_features = 0"});
  // A calibration uncertainty needs both sigmas.
  ExpectCli({"tools/rigloc/rigloc localize --map " + small.map_path + " --query " + small.folder +
                 "/queries/sunny --out-poses " + dir + "/p.tum --out-stats " + dir +
                 "/s.csv --calibration-sigma-m 0.02",
             2, "calibration_uncertainty"});
}

}  // namespace
}  // namespace rigloc

namespace rigloc {
namespace {

// rigloc eval measures position in 3D unless asked for the ground plane, and says which: an
// estimate 3 m above the truth and 0.1 m beside it is 3.002 m off in 3D, 0.1 m on the ground.
// rigloc map info reports the bytes per map point (issue 18): each file section, and the index a
// server builds from the stored neighbour lists.
TEST(CliTest, MapInfoReportsBytesPerPoint) {
  const auto& small = test::GetSmallWorld();
  ExpectCli({"tools/rigloc/rigloc map info --map " + small.map_path, 0, "file          NBRS "});
  ExpectCli({"tools/rigloc/rigloc map info --map " + small.map_path, 0, " per point)"});
  ExpectCli({"tools/rigloc/rigloc map info --map " + small.map_path, 0,
             "co-visible neighbours from the file)"});
}

TEST(CliTest, EvalSaysHowItMeasuresPosition) {
  const std::string dir = test::MakeTempDir("cli-eval");
  std::ofstream(dir + "/gt.txt") << "0 0 0 0 0 0 0 1\n1 1 0 0 0 0 0 1\n";
  std::ofstream(dir + "/est.txt") << "0 0.1 0 3 0 0 0 1\n1 1.1 0 3 0 0 0 1\n";
  const std::string eval = test::BinDir() + "/tools/rigloc/rigloc eval --groundtruth " + dir +
                           "/gt.txt --estimate " + dir + "/est.txt";
  std::string output;
  ASSERT_EQ(test::RunCommand(eval, &output), 0) << output;
  EXPECT_NE(output.find("med_pos_3d"), std::string::npos) << output;
  EXPECT_NE(output.find("3.002m"), std::string::npos) << output;
  ASSERT_EQ(test::RunCommand(eval + " --position ground-plane", &output), 0) << output;
  EXPECT_NE(output.find("med_pos_xy"), std::string::npos) << output;
  EXPECT_NE(output.find("0.100m"), std::string::npos) << output;
}

// --json: one object per printed row (the tiny carrig workload's rig-vs-cameras table).
TEST(CliTest, BenchWritesItsRowsAsJson) {
  const std::string dir = test::MakeTempDir("cli-json");
  const std::string bench = test::BinDir() + "/bench/rigloc-bench --workload carrig --rig-vs-cameras --work-dir " + dir;
  std::string output;
  ASSERT_EQ(test::RunCommand(bench + " --json " + dir + "/rows.json", &output), 0) << output;
  const std::string json = ReadFileBytes(dir + "/rows.json");
  EXPECT_EQ(json.rfind("[\n  {\"table\": \"rig_vs_cameras\"", 0), 0u) << json;
  EXPECT_NE(json.find("\"method\": \"rig mode +g\""), std::string::npos) << json;
  EXPECT_NE(json.find("\"ratio\": "), std::string::npos) << json;
  ASSERT_GE(json.size(), 4u);
  EXPECT_EQ(json.substr(json.size() - 4), "}\n]\n") << json;
  EXPECT_NE(test::RunCommand(bench + " --json /nonexistent/dir/rows.json", &output), 0);
  EXPECT_NE(output.find("rows.json"), std::string::npos) << output;
}

// rigloc localize warms up by default; without it the statistics mark the first frame cold,
// and a statistics file with a bad cold field is refused naming its line.
TEST(CliTest, LocalizeMarksAColdFirstFrame) {
  const auto& small = test::GetSmallWorld();
  const std::string dir = test::MakeTempDir("cli-cold");
  const std::string localize = test::BinDir() + "/tools/rigloc/rigloc localize --map " +
                               small.map_path + " --query " + small.folder +
                               "/queries/sunny --out-poses " + dir + "/p.tum --out-stats " + dir;
  std::string output;
  for (const bool warm : {true, false}) {
    const std::string stats = dir + (warm ? "/warm.csv" : "/cold.csv");
    ASSERT_EQ(test::RunCommand(localize + (warm ? "/warm.csv" : "/cold.csv --warm-up=false"), &output), 0)
        << output;
    const std::vector<FrameStats> frames = ReadFrameStatsCsv(stats);
    ASSERT_GE(frames.size(), 2u);
    EXPECT_EQ(frames[0].cold, !warm);
    for (size_t i = 1; i < frames.size(); ++i) EXPECT_FALSE(frames[i].cold) << i;
  }
  std::ofstream(dir + "/bad.csv") << "timestamp,status,runtime_ms,num_features,num_matches,"
                                     "num_inliers,inliers_per_camera,calibration_suspects,cold\n"
                                     "0,localized,1.0,10,5,5,5,,yes\n";
  test::ExpectInputError([&] { ReadFrameStatsCsv(dir + "/bad.csv"); }, {"bad.csv:2", "cold"});
  // The reason column: commas and quotes survive the round trip; an unclosed quote is named.
  FrameStats with_reason;
  with_reason.status = "rejected";
  with_reason.reason = "pose is 5.7 m from the prior, beyond \"d\"";
  WriteFrameStatsCsv(dir + "/reason.csv", {with_reason});
  const std::vector<FrameStats> read_back = ReadFrameStatsCsv(dir + "/reason.csv");
  ASSERT_EQ(read_back.size(), 1u);
  EXPECT_EQ(read_back[0].reason, with_reason.reason);
  EXPECT_EQ(read_back[0].status, "rejected");
  std::ofstream(dir + "/open_quote.csv") << "timestamp,status,runtime_ms,num_features,num_matches,"
                                            "num_inliers,inliers_per_camera,calibration_suspects,cold,reason\n"
                                            "0,rejected,1.0,10,5,5,5,,0,\"no end\n";
  test::ExpectInputError([&] { ReadFrameStatsCsv(dir + "/open_quote.csv"); }, {"open_quote.csv:2", "quoted field"});
}

}  // namespace
}  // namespace rigloc
