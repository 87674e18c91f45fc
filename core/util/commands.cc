#include "core/util/commands.h"

#include <CLI/CLI.hpp>

#include <iostream>
#include <sstream>

#include "core/util/error.h"

namespace rigloc {
namespace {

class Formatter : public CLI::Formatter {
 public:
  std::string make_usage(const CLI::App*, std::string) const override { return ""; }
};

std::vector<std::string> Words(const std::string& path) {
  std::vector<std::string> words;
  std::istringstream stream(path);
  for (std::string word; stream >> word;) words.push_back(word);
  return words;
}

}  // namespace

CommandSet::CommandSet(std::string program, std::string usage)
    : program_(std::move(program)), app_(std::make_unique<CLI::App>(std::move(usage), program_)) {
  app_->formatter(std::make_shared<Formatter>());
  app_->get_formatter()->column_width(16);
  app_->require_subcommand(1);
}
CommandSet::~CommandSet() = default;

void CommandSet::Add(const std::string& path, const std::string& description, Run run) {
  const std::vector<std::string> words = Words(path);
  RIGLOC_ASSERT(words.size() == 1 || words.size() == 2);
  CLI::App* parent = app_.get();
  if (words.size() == 2) {
    CLI::App* group = nullptr;
    for (CLI::App* existing : app_->get_subcommands({}))
      if (existing->get_name() == words[0]) group = existing;
    if (!group) {
      group = app_->add_subcommand(words[0], "");
      group->group("Commands");
      group->require_subcommand(1);
      group->formatter(app_->get_formatter());
    }
    parent = group;
  }
  CLI::App* command = parent->add_subcommand(words.back(), description);
  command->group("Commands");
  // The command's arguments, --help included, go to its own Flags.
  command->prefix_command();
  command->set_help_flag();
  command->allow_extras();
  if (words.size() == 2) {  // the top-level help lists a group's commands by name
    std::string listed;
    for (const CLI::App* sibling : parent->get_subcommands({}))
      listed += (listed.empty() ? "" : ", ") + sibling->get_name();
    parent->description("commands: " + listed + " (" + program_ + " " + words[0] + " --help)");
  }
  commands_.push_back({words, command, std::move(run)});
}

std::string CommandSet::Choices(const CLI::App* group) const {
  std::string choices;
  for (const Command& command : commands_) {
      if (group != app_.get() && command.app->get_parent() != group) continue;
    std::string path;
    for (const std::string& word : command.words) path += (path.empty() ? "" : " ") + word;
    choices += (choices.empty() ? "" : ", ") + path;
  }
  return choices;
}

std::string CommandSet::Help() const { return app_->help(); }

int CommandSet::Dispatch(const std::vector<std::string>& args) {
  if (args.empty()) {
    std::cout << Help();
    return 2;
  }
  std::vector<std::string> reversed(args.rbegin(), args.rend());  // CLI11 takes them reversed
  try {
    app_->parse(reversed);
  } catch (const CLI::CallForHelp&) {
    const std::vector<CLI::App*> groups = app_->get_subcommands();  // "rigloc map --help"
    std::cout << (groups.empty() ? Help() : groups.front()->help());
    return 0;
  } catch (const CLI::ParseError&) {
    // A group without its command ("rigloc map"), an unknown command in it, or an unknown one.
    for (CLI::App* group : app_->get_subcommands()) {
      if (args.size() < 2)
        ThrowInputError("'", program_, " ", group->get_name(), "' needs a command: ", Choices(group));
      ThrowInputError("unknown command '", group->get_name(), " ", args[1], "' (", Choices(group), ")");
    }
    ThrowInputError("unknown command '", args.front(), "' (", Choices(app_.get()), ")");
  }
  for (const Command& command : commands_)
    if (command.app->parsed()) return command.run(command.app->remaining());
  ThrowInputError("unknown command '", args.front(), "' (", Choices(app_.get()), ")");
}

}  // namespace rigloc
