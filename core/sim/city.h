// A synthetic city (docs/SIMULATION.md, "City"): a grid of square blocks with streets between
// them, the blocks filled by buildings whose facades line the streets, and the closed route a
// mapping car drives to cover every street.
#pragma once

#include <Eigen/Core>
#include <vector>

namespace rigloc {

class CityGrid {
 public:
  // blocks_x x blocks_y blocks of block_size metres (centre line to centre line), centred on the
  // origin; buildings stand facade_offset metres back from each street's centre line. Throws
  // InputError unless both counts are even and in 2..200 (the route below closes for even counts)
  // and a block leaves room for buildings (block_size > 2 facade_offset + 4).
  CityGrid(int blocks_x, int blocks_y, double block_size, double facade_offset);

  // One block-long stretch of street between adjacent intersections.
  struct Street {
    Eigen::Vector2d from, to;
    bool north_south;  // false: east-west
  };
  // Every stretch once: the east-west ones row by row, then the north-south ones.
  std::vector<Street> Streets() const;
  // Metres of street (each stretch counted once).
  double street_length() const;
  // The corners of a closed route that drives every street at least once: the east-west streets
  // as a serpentine from the south-west corner northwards, then the north-south streets as a
  // serpentine from the north-east corner westwards, back to the start. Only turns are corners.
  std::vector<Eigen::Vector2d> Route() const;
  // True if the straight line from a to b passes through a building block (the square between
  // four streets, its faces facade_offset from their centre lines, shrunk by 1 m so that a facade
  // point does not hide itself). Heights are ignored: buildings are taller than the rig.
  bool Occluded(const Eigen::Vector2d& a, const Eigen::Vector2d& b) const;

  int blocks_x() const { return blocks_x_; }
  int blocks_y() const { return blocks_y_; }
  double block_size() const { return block_size_; }

 private:
  Eigen::Vector2d Intersection(int i, int j) const;
  int blocks_x_, blocks_y_;
  double block_size_, facade_offset_;
  Eigen::Vector2d south_west_;  // intersection (0, 0)
};

}  // namespace rigloc
