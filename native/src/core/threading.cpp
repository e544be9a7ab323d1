#include "core/threading.h"

#include <algorithm>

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
}  // namespace

ThreadPool::ThreadPool(int threads) {
  if (threads <= 0) threads = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  size_ = threads;
  threads_.reserve(static_cast<size_t>(size_ - 1));
  for (int i = 1; i < size_; ++i) threads_.emplace_back([this, i] { worker_loop(i); });
}

ThreadPool::~ThreadPool() {
  {
    std::lock_guard<std::mutex> lock(mutex_);
    stop_ = true;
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
    std::lock_guard<std::mutex> lock(mutex_);
    if (!error_) error_ = std::current_exception();
  }
}

void ThreadPool::worker_loop(int index) {
  uint64_t seen = 0;
  for (;;) {
    {
      std::unique_lock<std::mutex> lock(mutex_);
      wake_.wait(lock, [&] { return stop_ || generation_ != seen; });
      if (stop_) return;
      seen = generation_;
      if (index >= chunks_) continue;  // this job has fewer chunks than workers
    }
    run_chunk(index);
    std::lock_guard<std::mutex> lock(mutex_);
    if (--pending_ == 0) done_.notify_one();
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
  {
    std::lock_guard<std::mutex> lock(mutex_);
    fn_ = &fn;
    begin_ = begin;
    end_ = end;
    chunks_ = chunks;
    pending_ = chunks;
    error_ = nullptr;
    ++generation_;
  }
  wake_.notify_all();
  run_chunk(0);
  std::exception_ptr error;
  {
    std::unique_lock<std::mutex> lock(mutex_);
    --pending_;
    done_.wait(lock, [&] { return pending_ == 0; });
    error = error_;
    error_ = nullptr;
    fn_ = nullptr;
  }
  if (error) std::rethrow_exception(error);
}

}  // namespace motionclr
