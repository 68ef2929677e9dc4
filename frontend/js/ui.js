// The building blocks once kept here live in widgets/ (page frame, badges, notices).
// Re-exported so that a page still importing "../ui.js" keeps working; new code
// imports from widgets/ directly.

export { breadcrumbs, card, pageHead } from "./widgets/page.js";
export { badge, KIND_LABEL, resultBadge, statusBadge } from "./widgets/badges.js";
export { errorNotice } from "./widgets/notice.js";
