// Style transfer: queries decide which frames a frame gathers from; taking them from the style
// row while keeping the content row's keys and values makes the content move with the style
// row's temporal pattern.
#include "edit/controllers.h"

namespace motionclr::edit {

unsigned Style::hooks(const AttentionContext& ctx) {
  return ctx.kind == AttentionKind::Self && gate.open(ctx) ? kHookQKV : kHookNone;
}

void Style::on_qkv(const AttentionContext& ctx, const AttentionQKV& qkv) {
  if (ctx.kind != AttentionKind::Self || !gate.open(ctx)) return;
  for (const RowPair& p : rows.resolve(ctx)) {
    if (p.dst != p.src) qkv.q(p.dst) = qkv.q(p.src);
  }
}

}  // namespace motionclr::edit
