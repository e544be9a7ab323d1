// A small fixed-size thread pool with a blocking parallel_for.
//
// Determinism contract: parallel_for splits [begin, end) into contiguous chunks that depend only
// on the range, the grain and the pool size, and every index is processed exactly once. Callers
// keep results reproducible by never reducing floats across chunks in completion order (each
// output element is produced by exactly one index). With that, results are bit-identical run to
// run for a given thread count; the engine's kernels go further and are independent of it.
//
// The calling thread takes part as worker 0, so a pool of size 1 spawns no thread at all.
// A parallel_for issued from inside a task (nested) runs inline on that worker.
// One pool serves one caller at a time; concurrent runs each own their pool.
#pragma once
#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <exception>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "core/precision.h"

namespace motionclr {

// The worker count a request for `requested` threads gets: 0 means every hardware thread, and
// more than the hardware has is capped at it (100000 threads starved a machine: each one is a
// stack and a scheduler entry, and none runs faster than the cores). When it caps, `note` (if
// given) gets a sentence saying so. Negative counts throw motionclr::Error.
int resolve_threads(int requested, std::string* note = nullptr);

class ThreadPool {
 public:
  // threads <= 0 picks std::thread::hardware_concurrency() (at least 1).
  explicit ThreadPool(int threads = 1);
  ~ThreadPool();
  ThreadPool(const ThreadPool&) = delete;
  ThreadPool& operator=(const ThreadPool&) = delete;

  int size() const { return size_; }
  // True on a thread that is executing a pool task (a parallel_for there would run inline).
  static bool in_task();

  // Task signature: fn(chunk_begin, chunk_end, worker_index). Chunks are contiguous; there are at
  // most min(size(), ceil((end - begin) / grain)) of them. Blocks until all chunks are done.
  // An exception thrown by a task is rethrown here (the first one; the others are dropped).
  using RangeFn = std::function<void(int64_t, int64_t, int)>;
  void parallel_for(int64_t begin, int64_t end, const RangeFn& fn, int64_t grain = 1);

  // Number of chunks parallel_for would use for this range (for callers sizing per-chunk scratch).
  int chunks_for(int64_t count, int64_t grain = 1) const;

  // Same split parallel_for uses: bounds of chunk i of n over [begin, end).
  static int64_t chunk_begin(int64_t begin, int64_t end, int n, int i) {
    return begin + (end - begin) * i / n;
  }

 private:
  void worker_loop(int index);
  void run_chunk(int index);

  // One mailbox per worker: the caller bumps the ticket of each worker a job needs, so workers a
  // job does not use are neither woken nor allowed to read a job that is being replaced.
  struct alignas(64) Slot {
    std::atomic<uint64_t> ticket{0};
  };

  int size_ = 1;
  std::vector<std::thread> threads_;
  std::unique_ptr<Slot[]> slots_;
  uint64_t job_ = 0;  // last ticket issued (caller side)
  std::mutex mutex_;
  std::condition_variable wake_;
  std::condition_variable done_;
  // Current job: written by the caller before the tickets, stable until pending_ reaches 0.
  const RangeFn* fn_ = nullptr;
  int64_t begin_ = 0, end_ = 0;
  int chunks_ = 0;
  unsigned fp_mode_ = 0;  // caller's floating-point control state, applied by workers
  Precision precision_ = Precision::F32;  // caller's GEMM precision, applied by workers
  std::atomic<int> pending_{0};           // worker chunks not finished yet
  std::atomic<int> sleepers_{0};
  std::atomic<bool> caller_sleeping_{false};
  std::atomic<bool> stop_{false};
  std::mutex error_mutex_;
  std::exception_ptr error_;
};

// Flush-to-zero / denormals-are-zero for the current thread while in scope (x86; elsewhere a
// no-op). Denormal floats make every FMA that touches them take a microcode assist, which
// turned whole forward passes several times slower; values that small are far below the
// model's precision, so the engine runs with them flushed. The previous mode is restored, so the
// host application's floating-point environment is left as it was.
// Pool workers adopt the calling thread's mode for each job, so results do not depend on
// which thread computed what.
class ScopedFlushDenormals {
 public:
  ScopedFlushDenormals();
  ~ScopedFlushDenormals();
  ScopedFlushDenormals(const ScopedFlushDenormals&) = delete;
  ScopedFlushDenormals& operator=(const ScopedFlushDenormals&) = delete;

 private:
  unsigned saved_ = 0;
};

// Runs fn over [begin, end) on pool when given (and useful), inline otherwise.
inline void parallel_for(ThreadPool* pool, int64_t begin, int64_t end,
                         const ThreadPool::RangeFn& fn, int64_t grain = 1) {
  if (pool && pool->size() > 1 && end - begin > grain) {
    pool->parallel_for(begin, end, fn, grain);
  } else if (end > begin) {
    fn(begin, end, 0);
  }
}

}  // namespace motionclr
