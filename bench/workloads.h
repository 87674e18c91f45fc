// The seeded benchmark worlds shared by rigloc-bench and rigloc-fusion-bench, simulated and
// mapped once and cached in a work folder.
#pragma once

#include <string>

#include "core/map/map_builder.h"
#include "core/sim/world.h"

namespace rigloc {

struct Workload {
  std::string name;
  SimOptions sim;
  MapBuilderOptions map;
};

// onenorth: 4 cameras (front, left, rear, right), a few hundred features each, sunny + overcast
// (the demo world); robotcar: 3 cameras (left, rear, right), ~4000 features each, overcast.
// Throws InputError for another name. With `repeats` > 1 each condition also gets traversals
// NAME-2 .. NAME-<repeats> (ConditionByName), after all of the workload's own.
Workload MakeWorkload(const std::string& name, int repeats = 1);

// Where a workload is cached under a work folder: <work_dir>/<name>, or with repeats
// <work_dir>/<name>-x<repeats> (so that the one-traversal cache stays as it is).
std::string WorkloadDir(const std::string& work_dir, const std::string& name, int repeats = 1);


// Simulates and maps the workload into `dir` (world/, map.rlm) unless its cache matches.
void Prepare(const Workload& workload, const std::string& dir);

}  // namespace rigloc
