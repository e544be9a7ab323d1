#include "core/threading.h"

#include <algorithm>

#include "motionclr/error.h"

// The spin-wait hint. On ARM64 a spin of sched_yield system calls (std::this_thread::yield)
// would cost microseconds per turn instead of a few cycles; `isb` is the usual short stall there.
#if defined(__x86_64__) || defined(_M_X64) || defined(__i386__) || defined(_M_IX86)
#include <immintrin.h>
#define MOTIONCLR_CPU_RELAX() _mm_pause()
#define MOTIONCLR_HAS_MXCSR 1
#elif defined(__aarch64__) && (defined(__GNUC__) || defined(__clang__))
#define MOTIONCLR_CPU_RELAX() __asm__ __volatile__("isb" ::: "memory")
#elif defined(_M_ARM64)
#include <intrin.h>
#define MOTIONCLR_CPU_RELAX() __isb(_ARM64_BARRIER_SY)
#else
#define MOTIONCLR_CPU_RELAX() std::this_thread::yield()
#endif

namespace motionclr {

namespace {
// True while this thread executes a pool task: a nested parallel_for then runs inline, because
// waiting for workers that are all busy with the outer job would deadlock.
thread_local bool t_in_task = false;

struct TaskScope {
  bool previous;
  TaskScope() : previous(t_in_task) { t_in_task = true; }
  ~TaskScope() { t_in_task = previous; }
};

// A forward issues hundreds of short parallel regions; spinning briefly before sleeping saves
// the wake-up latency of a condition variable between them. The spin is bounded so that a
// machine shared with other work does not lose much to it.
constexpr int kSpin = 4000;
}  // namespace

bool ThreadPool::in_task() { return t_in_task; }

namespace {
unsigned fp_mode_get() {
#if defined(MOTIONCLR_HAS_MXCSR)
  return _mm_getcsr();
#else
  return 0;
#endif
}
void fp_mode_set(unsigned mode) {
#if defined(MOTIONCLR_HAS_MXCSR)
  _mm_setcsr(mode);
#else
  (void)mode;
#endif
}
}  // namespace

ScopedFlushDenormals::ScopedFlushDenormals() : saved_(fp_mode_get()) {
#if defined(MOTIONCLR_HAS_MXCSR)
  fp_mode_set(saved_ | 0x8040u);  // FTZ (bit 15) | DAZ (bit 6)
#endif
}

ScopedFlushDenormals::~ScopedFlushDenormals() { fp_mode_set(saved_); }

int resolve_threads(int requested, std::string* note) {
  if (requested < 0)
    throw Error("threads must be >= 0 (0: every hardware thread), got " +
                std::to_string(requested));
  // hardware_concurrency() may report 0 when it cannot tell; 1 is then the safe count.
  const int hw = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  if (requested == 0) return hw;
  if (requested > hw) {
    if (note)
      *note = "threads " + std::to_string(requested) + " is more than this machine's " +
              std::to_string(hw) + " hardware threads; using " + std::to_string(hw);
    return hw;
  }
  return requested;
}

// The pool itself takes any positive count: tests use more workers than cores to exercise the
// chunking; requests go through resolve_threads first.
ThreadPool::ThreadPool(int threads) {
  if (threads <= 0) threads = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  size_ = threads;
  slots_.reset(new Slot[static_cast<size_t>(size_)]);
  threads_.reserve(static_cast<size_t>(size_ - 1));
  for (int i = 1; i < size_; ++i) threads_.emplace_back([this, i] { worker_loop(i); });
}

ThreadPool::~ThreadPool() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stop_.store(true);
  }
  wake_.notify_all();
  for (auto& t : threads_) t.join();
}

int ThreadPool::chunks_for(int64_t count, int64_t grain) const {
  if (count <= 0) return 0;
  grain = std::max<int64_t>(1, grain);
  const int64_t by_grain = (count + grain - 1) / grain;
  return static_cast<int>(std::min<int64_t>(size_, by_grain));
}

void ThreadPool::run_chunk(int index) {
  const int64_t b = chunk_begin(begin_, end_, chunks_, index);
  const int64_t e = chunk_begin(begin_, end_, chunks_, index + 1);
  try {
    TaskScope scope;
    if (e > b) (*fn_)(b, e, index);
  } catch (...) {
    std::lock_guard<std::mutex> lock(error_mutex_);
    if (!error_) error_ = std::current_exception();
  }
}

void ThreadPool::worker_loop(int index) {
  std::atomic<uint64_t>& ticket = slots_[static_cast<size_t>(index)].ticket;
  uint64_t seen = 0;
  for (;;) {
    // Wait for a new ticket: spin first, then sleep. The sleeper count and the ticket are both
    // sequentially consistent, so either the caller sees this sleeper or this sleeper sees the
    // new ticket (no lost wake-up).
    uint64_t t = ticket.load();
    for (int s = 0; t == seen && s < kSpin && !stop_.load(std::memory_order_relaxed); ++s) {
      MOTIONCLR_CPU_RELAX();
      t = ticket.load();
    }
    if (t == seen) {
      std::unique_lock<std::mutex> lock(mutex_);
      sleepers_.fetch_add(1);
      wake_.wait(lock, [&] { return stop_.load() || ticket.load() != seen; });
      sleepers_.fetch_sub(1);
      t = ticket.load();
    }
    if (t == seen && stop_.load()) return;
    seen = t;
    {
      const unsigned own = fp_mode_get();
      if (own != fp_mode_) fp_mode_set(fp_mode_);
      // The caller's GEMM precision too (core/precision.h), restored when the chunk is done.
      const ScopedPrecision precision(precision_);
      run_chunk(index);
      if (own != fp_mode_) fp_mode_set(own);
    }
    if (pending_.fetch_sub(1) == 1 && caller_sleeping_.load()) {
      // Last chunk and the caller went to sleep: wake it (under the mutex, so it cannot be
      // between its check and its wait).
      std::lock_guard<std::mutex> lock(mutex_);
      done_.notify_one();
    }
  }
}

void ThreadPool::parallel_for(int64_t begin, int64_t end, const RangeFn& fn, int64_t grain) {
  if (end <= begin) return;
  const int chunks = chunks_for(end - begin, grain);
  if (chunks <= 1 || t_in_task) {
    TaskScope scope;
    fn(begin, end, 0);
    return;
  }
  // The job fields are written before the tickets (seq_cst stores) and read by the workers after
  // they observe their ticket; they stay unchanged until every participant has finished.
  fn_ = &fn;
  begin_ = begin;
  end_ = end;
  chunks_ = chunks;
  fp_mode_ = fp_mode_get();
  precision_ = current_precision();
  error_ = nullptr;
  pending_.store(chunks - 1);  // worker chunks; the caller runs chunk 0 itself
  ++job_;
  for (int i = 1; i < chunks; ++i) slots_[static_cast<size_t>(i)].ticket.store(job_);
  if (sleepers_.load() > 0) {
    std::lock_guard<std::mutex> lock(mutex_);
    wake_.notify_all();
  }
  run_chunk(0);
  for (int s = 0; pending_.load() != 0 && s < kSpin; ++s) MOTIONCLR_CPU_RELAX();
  if (pending_.load() != 0) {
    std::unique_lock<std::mutex> lock(mutex_);
    caller_sleeping_.store(true);
    done_.wait(lock, [&] { return pending_.load() == 0; });
    caller_sleeping_.store(false);
  }
  fn_ = nullptr;
  std::exception_ptr error;
  {
    std::lock_guard<std::mutex> lock(error_mutex_);
    error = error_;
    error_ = nullptr;
  }
  if (error) std::rethrow_exception(error);
}

}  // namespace motionclr
