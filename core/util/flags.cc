#include "core/util/flags.h"

#include <CLI/CLI.hpp>

#include <algorithm>
#include <cmath>

#include "core/util/error.h"
#include "core/util/strings.h"

namespace rigloc {
namespace {

// The command's own usage text replaces CLI11's "Usage:" line.
class Formatter : public CLI::Formatter {
 public:
  std::string make_usage(const CLI::App*, std::string) const override { return ""; }
};

// CLI11 validators: on error they return the message CLI11 reports as "--name: message".
CLI::Validator FiniteNumber() {
  return CLI::Validator(
      [](std::string& text) -> std::string {
        try {
          ParseDouble(text, "");
        } catch (const InputError&) {
          return "'" + text + "' is not a finite number";
        }
        return "";
      },
      "");
}
CLI::Validator Integer() {
  return CLI::Validator(
      [](std::string& text) -> std::string {
        try {
          ParseInt(text, "");
        } catch (const InputError&) {
          return "'" + text + "' is not an integer";
        }
        return "";
      },
      "");
}
CLI::Validator TrueOrFalse() {
  return CLI::Validator(
      [](std::string& text) -> std::string {
        return text == "true" || text == "false" ? "" : "'" + text + "' is not true or false";
      },
      "");
}

// CLI11's parse errors as rigloc's one-line messages (tests/flags_test.cc has each).
[[noreturn]] void ThrowParseError(const CLI::ParseError& error, const CLI::App& app) {
  const std::string what = error.what();
  if (dynamic_cast<const CLI::ExtrasError*>(&error)) {
    const std::vector<std::string> extras = app.remaining();
    const auto flag = std::find_if(extras.begin(), extras.end(),
                                   [](const std::string& arg) { return arg.rfind("--", 0) == 0; });
    if (flag != extras.end())
      ThrowInputError("unknown flag ", flag->substr(0, flag->find('=')), " (see --help)");
    ThrowInputError("unexpected argument '", extras.empty() ? what : extras.front(),
                    "' (flags are --name value or --name=value; see --help)");
  }
  if (dynamic_cast<const CLI::ArgumentMismatch*>(&error) && what.find("missing") != std::string::npos)
    ThrowInputError("flag ", what.substr(0, what.find(':')), " needs a value");
  if (dynamic_cast<const CLI::RequiredError*>(&error)) ThrowInputError("flag ", what, " (see --help)");
  ThrowInputError("flag ", what);
}

}  // namespace

Flags::Flags(std::string usage) : app_(std::make_unique<CLI::App>(std::move(usage))) {
  app_->formatter(std::make_shared<Formatter>());
  app_->get_formatter()->column_width(34);
  app_->option_defaults()->always_capture_default();
  // A flag given twice: the last one counts (as scripts that append an override expect).
  app_->option_defaults()->multi_option_policy(CLI::MultiOptionPolicy::TakeLast);
}
Flags::~Flags() = default;
Flags::Flags(Flags&&) noexcept = default;
Flags& Flags::operator=(Flags&&) noexcept = default;

Flags::Flag& Flags::Declare(const std::string& name, Kind kind) {
  RIGLOC_ASSERT(!flags_.count(name));
  Flag& flag = flags_[name];
  flag.kind = kind;
  return flag;
}

void Flags::AddString(const std::string& name, std::string default_value, std::string help) {
  Flag& flag = Declare(name, Kind::kString);
  flag.text = std::move(default_value);
  flag.option = app_->add_option("--" + name, flag.text, std::move(help));
}
void Flags::AddDouble(const std::string& name, double default_value, std::string help) {
  Flag& flag = Declare(name, Kind::kDouble);
  flag.number = default_value;
  flag.option = app_->add_option("--" + name, flag.number, std::move(help))->check(FiniteNumber());
}
void Flags::AddInt(const std::string& name, long long default_value, std::string help) {
  Flag& flag = Declare(name, Kind::kInt);
  flag.integer = default_value;
  flag.option = app_->add_option("--" + name, flag.integer, std::move(help))->check(Integer());
}
void Flags::AddBool(const std::string& name, bool default_value, std::string help) {
  Flag& flag = Declare(name, Kind::kBool);
  flag.text = default_value ? "true" : "false";
  // Zero or one value: the value, when given, is checked; alone the flag means true (Parse). No
  // default_str: CLI11 would put it in the results of a flag given alone.
  flag.option = app_->add_option("--" + name)
                    ->description(std::move(help))
                    ->expected(0, 1)
                    ->type_name("[true|false]=" + flag.text)  // CLI11's look of a default
                    ->check(TrueOrFalse());
}
void Flags::AddRequired(const std::string& name, std::string help) {
  Flag& flag = Declare(name, Kind::kString);
  flag.option = app_->add_option("--" + name, flag.text, std::move(help))->required();
}

bool Flags::Parse(const std::vector<std::string>& args) {
  std::vector<std::string> reversed(args.rbegin(), args.rend());  // CLI11 takes them reversed
  try {
    app_->parse(reversed);
  } catch (const CLI::CallForHelp&) {
    return false;
  } catch (const CLI::ParseError& error) {
    ThrowParseError(error, *app_);
  }
  for (auto& [name, flag] : flags_) {
    if (flag.kind != Kind::kBool || flag.option->count() == 0) continue;
    const std::vector<std::string>& results = flag.option->results();
    flag.text = results.empty() || results.back().empty() ? "true" : results.back();
  }
  return true;
}

std::string Flags::Help() const { return app_->help(); }

const Flags::Flag& Flags::Find(const std::string& name) const {
  const auto it = flags_.find(name);
  RIGLOC_ASSERT(it != flags_.end());
  return it->second;
}

std::string Flags::GetString(const std::string& name) const {
  const Flag& flag = Find(name);
  switch (flag.kind) {
    case Kind::kDouble:
      return flag.option->as<std::string>();
    case Kind::kInt:
      return std::to_string(flag.integer);
    case Kind::kString:
    case Kind::kBool:
      break;
  }
  return flag.text;
}
double Flags::GetDouble(const std::string& name) const {
  const Flag& flag = Find(name);
  RIGLOC_ASSERT(flag.kind == Kind::kDouble || flag.kind == Kind::kInt);
  return flag.kind == Kind::kInt ? static_cast<double>(flag.integer) : flag.number;
}
long long Flags::GetInt(const std::string& name) const {
  const Flag& flag = Find(name);
  RIGLOC_ASSERT(flag.kind == Kind::kInt);
  return flag.integer;
}
bool Flags::GetBool(const std::string& name) const {
  const Flag& flag = Find(name);
  RIGLOC_ASSERT(flag.kind == Kind::kBool);
  return flag.text == "true";
}
bool Flags::WasSet(const std::string& name) const { return Find(name).option->count() > 0; }

}  // namespace rigloc
