// Subcommand dispatch on CLI11 for the executables with several commands (rigloc, rigloc-client):
// each command is a path of one or two words ("sim", "map build") with a one-line description
// and a function of the arguments after it, which parses them with its own Flags (flags.h). CLI11
// finds the command and writes the command list; unknown or missing commands are one-line
// InputErrors that list the choices.
#pragma once

#include <functional>
#include <memory>
#include <string>
#include <vector>

namespace CLI {
class App;
}  // namespace CLI

namespace rigloc {

class CommandSet {
 public:
  using Run = std::function<int(const std::vector<std::string>& args)>;

  // `usage`: the first line of the help, e.g. "rigloc COMMAND [flags]".
  CommandSet(std::string program, std::string usage);
  ~CommandSet();

  // Commands are listed in the order added; a two-word path makes its first word a group.
  void Add(const std::string& path, const std::string& description, Run run);

  // No arguments: prints the help and returns 2; "--help"/"-h": prints it and returns 0.
  // Otherwise runs the command on the rest of the arguments and returns its result. Throws
  // InputError for an unknown or incomplete command.
  int Dispatch(const std::vector<std::string>& args);
  std::string Help() const;

 private:
  struct Command {
    std::vector<std::string> words;
    CLI::App* app;
    Run run;
  };
  std::string Choices(const CLI::App* group) const;

  std::string program_;
  std::unique_ptr<CLI::App> app_;
  std::vector<Command> commands_;
};

}  // namespace rigloc
