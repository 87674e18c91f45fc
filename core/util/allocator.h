// Process-wide allocator settings for programs that localize frame after frame.
#pragma once

namespace rigloc {

// glibc's malloc gives a large freed block back to the kernel (allocations above a dynamic
// threshold are mmapped and unmapped when freed; free memory above 128 KB at the top of the
// heap is trimmed), so the next frame's buffers of the same size fault in every page again.
// In this VM that cost a rig of three 12k-feature Strecha images 16 of its 48 ms
// (docs/BENCHMARKS.md, "Rigs against single images"). This fixes the thresholds so that
// blocks up to 32 MB come from the heap and up to 256 MB of free heap is kept for reuse;
// larger blocks (a map's arrays) are still mmapped. Call once at the start of main, before
// threads start. Returns false if the C library refused (then nothing changed).
bool KeepFreedMemoryForReuse();

}  // namespace rigloc
