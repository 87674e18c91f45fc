#include <gtest/gtest.h>

#include "core/util/error.h"
#include "core/util/flags.h"

namespace rigloc {
namespace {

Flags MakeFlags() {
  Flags flags("usage");
  flags.AddRequired("map", "map");
  flags.AddInt("threads", 2, "threads");
  flags.AddDouble("ratio", 0.7, "ratio");
  flags.AddBool("verbose", false, "verbose");
  return flags;
}

TEST(FlagsTest, ParsesBothForms) {
  Flags flags = MakeFlags();
  ASSERT_TRUE(flags.Parse({"--map", "a.rlm", "--threads=4", "--verbose", "--ratio", "0.8"}));
  EXPECT_EQ(flags.GetString("map"), "a.rlm");
  EXPECT_EQ(flags.GetInt("threads"), 4);
  EXPECT_DOUBLE_EQ(flags.GetDouble("ratio"), 0.8);
  EXPECT_TRUE(flags.GetBool("verbose"));
}

TEST(FlagsTest, HelpReturnsFalse) {
  Flags flags = MakeFlags();
  EXPECT_FALSE(flags.Parse({"--help"}));
  const std::string help = flags.Help();
  EXPECT_EQ(help.rfind("usage", 0), 0u) << help;  // the command's own usage comes first
  EXPECT_NE(help.find("--threads INT=2"), std::string::npos) << help;
  EXPECT_NE(help.find("--map TEXT REQUIRED"), std::string::npos) << help;
  EXPECT_NE(help.find("--verbose [true|false]=false"), std::string::npos) << help;
}

TEST(FlagsTest, BooleansDefaultsAndWasSet) {
  Flags flags = MakeFlags();
  ASSERT_TRUE(flags.Parse({"--map", "m", "--verbose", "false", "--threads", "-3"}));
  EXPECT_FALSE(flags.GetBool("verbose"));
  EXPECT_TRUE(flags.WasSet("verbose"));
  EXPECT_EQ(flags.GetInt("threads"), -3);
  EXPECT_DOUBLE_EQ(flags.GetDouble("ratio"), 0.7);
  EXPECT_FALSE(flags.WasSet("ratio"));
  Flags alone = MakeFlags();
  ASSERT_TRUE(alone.Parse({"--verbose", "--map=x"}));
  EXPECT_TRUE(alone.GetBool("verbose"));
  Flags twice = MakeFlags();
  ASSERT_TRUE(twice.Parse({"--map", "a", "--threads", "3", "--map", "b"}));  // the last counts
  EXPECT_EQ(twice.GetString("map"), "b");
  EXPECT_EQ(alone.GetString("map"), "x");
}

TEST(FlagsTest, BadInputNamesTheFlag) {
  auto expect_error = [](std::vector<std::string> args, const std::string& fragment) {
    Flags flags = MakeFlags();
    try {
      flags.Parse(args);
      FAIL() << "expected an error containing " << fragment;
    } catch (const InputError& error) {
      EXPECT_NE(std::string(error.what()).find(fragment), std::string::npos) << error.what();
    }
  };
  expect_error({"--map", "m", "--bogus", "1"}, "unknown flag --bogus");
  expect_error({"--map", "m", "--threads", "four"}, "flag --threads: 'four' is not an integer");
  expect_error({"--map", "m", "--ratio", "nan"}, "flag --ratio");
  expect_error({"--map"}, "flag --map needs a value");
  expect_error({"--threads", "3"}, "flag --map is required");
  expect_error({"--map", "m", "--verbose=maybe"}, "flag --verbose: 'maybe' is not true or false");
  expect_error({"--map", "m", "--verbose", "maybe"}, "flag --verbose: 'maybe' is not true or false");
  expect_error({"--map", "m", "--ratio", "inf"}, "flag --ratio: 'inf' is not a finite number");
  expect_error({"--map", "m", "--bogus=3"}, "unknown flag --bogus (see --help)");
  expect_error({"--map", "m", "stray"}, "unexpected argument 'stray'");
}

}  // namespace
}  // namespace rigloc
