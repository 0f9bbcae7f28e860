// Access (admin): tokens with roles (create, revoke; a new token is shown once) and the audit log.
import { del, get, post } from "../api.js";
import { act, badge, clear, fmt, h, toast } from "../ui.js";

export function mount(el, ctx) {
  if (!ctx.can("admin")) {
    el.append(h("div.page-head", h("h2", "Access")), h("div.locked-note", "Managing tokens needs the admin role."));
    return;
  }
  const tokens = h("table.list#token-list");
  const audit = h("table.list#audit-list");
  const created = h("div#token-created");
  const name = h("input#token-name", { placeholder: "who or what uses it, e.g. shift tablet 2" });
  const role = h("select#token-role", ["viewer", "operator", "admin"].map((r) => h("option", { value: r, selected: r === "operator" }, r)));
  el.append(
    h("div.page-head", h("h2", "Access"), h("span.spacer"), h("span.muted", "Tokens are stored hashed; a new token is shown only once.")),
    h("div.split.left",
      h("div.col",
        h("div.card", h("h3", "New token"),
          h("div.col", h("label", "name"), name, h("label", "role"), role,
            h("button.btn.primary#btn-token-create", { type: "button", onclick: (ev) => act(ev.currentTarget, create) }, "Create token"),
            created))),
      h("div.col",
        h("div.card", h("h3", "Tokens"), tokens),
        h("div.card", h("h3", "Audit log (newest first)"), h("div.scroll", { style: { maxHeight: "360px" } }, audit)))));

  async function create() {
    const t = await post("/api/tokens", { name: name.value.trim(), role: role.value });
    name.value = "";
    clear(created, h("div.locked-note", h("div", `Token for ${t.name} (${t.role}) — copy it now, it is not shown again:`),
      h("code#token-value", { style: { userSelect: "all", wordBreak: "break-all" } }, t.token)));
    toast("Token created", "ok");
    refresh();
  }

  async function refresh() {
    const [list, log] = await Promise.all([get("/api/tokens"), get("/api/audit?limit=100")]);
    clear(tokens, h("tr", h("th", "id"), h("th", "name"), h("th", "role"), h("th", "created"), h("th", "")),
      list.map((t) => h("tr", { dataset: { id: t.id } },
        h("td", `#${t.id}`), h("td", t.name), h("td", badge(t.role, t.role === "admin" ? "warn" : "info")),
        h("td", h("div", fmt.short(t.created_at)), h("div.muted", `by ${t.created_by}`)),
        h("td", t.revoked_at ? badge("revoked", "canceled") : h("button.btn.small.danger", {
          type: "button", disabled: t.id === ctx.me.id, title: t.id === ctx.me.id ? "this is your own token" : "revoke",
          onclick: (ev) => act(ev.currentTarget, async () => { await del(`/api/tokens/${t.id}`); refresh(); }, "Token revoked"),
        }, "Revoke")))));
    clear(audit, h("tr", h("th", "when"), h("th", "who"), h("th", "action"), h("th", "target")),
      log.map((a) => h("tr", h("td.mono", fmt.short(a.at)), h("td", a.who), h("td", badge(a.action.replaceAll("_", " "), "info")), h("td.mono", a.target))));
  }
  refresh().catch((e) => toast(e.message, "bad"));
}

export function unmount() {}
