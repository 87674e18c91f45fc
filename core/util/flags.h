// Command-line flags on CLI11: "--name value" or "--name=value", each flag declared with its type,
// default and help text; CLI11 parses, converts, validates and writes the help. Its errors become
// one-line InputErrors naming the flag: unknown flags, missing values, malformed numbers or
// booleans, missing required flags, stray arguments.
#pragma once

#include <map>
#include <memory>
#include <string>
#include <vector>

namespace CLI {
class App;
class Option;
}  // namespace CLI

namespace rigloc {

class Flags {
 public:
  // `usage`: the command's synopsis and description, printed at the top of the help.
  explicit Flags(std::string usage);
  ~Flags();
  Flags(Flags&&) noexcept;
  Flags& operator=(Flags&&) noexcept;

  void AddString(const std::string& name, std::string default_value, std::string help);
  // Finite numbers only ("nan" and "inf" are refused).
  void AddDouble(const std::string& name, double default_value, std::string help);
  void AddInt(const std::string& name, long long default_value, std::string help);
  // "--name" alone means true; "--name=false" or "--name false" sets it explicitly.
  void AddBool(const std::string& name, bool default_value, std::string help);
  // A flag without a default that must be given.
  void AddRequired(const std::string& name, std::string help);

  // Returns false if --help was given (Help() then has the text). Throws InputError otherwise.
  bool Parse(const std::vector<std::string>& args);
  std::string Help() const;

  std::string GetString(const std::string& name) const;
  double GetDouble(const std::string& name) const;
  long long GetInt(const std::string& name) const;
  bool GetBool(const std::string& name) const;
  bool WasSet(const std::string& name) const;

 private:
  enum class Kind { kString, kDouble, kInt, kBool };
  // Values are bound to CLI11 options by address: the map's nodes do not move.
  struct Flag {
    Kind kind = Kind::kString;
    std::string text;  // kString; kBool as "true"/"false"
    double number = 0;
    long long integer = 0;
    CLI::Option* option = nullptr;
  };
  Flag& Declare(const std::string& name, Kind kind);
  const Flag& Find(const std::string& name) const;

  std::unique_ptr<CLI::App> app_;
  std::map<std::string, Flag> flags_;
};

}  // namespace rigloc
