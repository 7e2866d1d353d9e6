# Copy to .github/workflows/gains-review.yml.  On a pull request that touches the
# generated firmware, post what the committed gains change (docs/review.md) as a
# comment, updated in place on every push, and in the job summary.
name: gains review

on:
  pull_request:
    paths:
      - "firmware/generated/**"

permissions:
  contents: read
  pull-requests: write  # the comment

jobs:
  gains-diff:
    runs-on: ubuntu-latest
    steps:
      - uses: actions/checkout@v4

      - name: Fetch the base branch
        run: git fetch --no-tags --depth=1 origin main:refs/remotes/origin/main

      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"

      - name: Install twsbr
        run: python -m pip install .

      - name: Diff the gains
        # exit 0 with a diff, 2 on bad input (the step fails); add --exit-code to fail on any change
        run: |
          twsbr diff origin/main:firmware/generated/gains.json firmware/generated/gains.json \
            --format markdown > gains-diff.md
          cat gains-diff.md >> "$GITHUB_STEP_SUMMARY"

      - name: Comment on the pull request
        # a fork's pull request gets a read-only token: it has the job summary only
        if: github.event.pull_request.head.repo.full_name == github.repository
        uses: actions/github-script@v7
        with:
          script: |
            const fs = require('fs');
            const marker = '<!-- twsbr-diff -->';  // the first line of twsbr diff's markdown
            const limit = 65000;                     // GitHub refuses comments over 65536 characters
            let body = fs.readFileSync('gains-diff.md', 'utf8');
            if (body.length > limit) {
              body = body.slice(0, limit) + '\n\n</details>\n\n(truncated: the whole diff is in the job summary)\n';
            }
            const { owner, repo } = context.repo;
            const issue_number = context.issue.number;
            const comments = await github.paginate(github.rest.issues.listComments, { owner, repo, issue_number });
            const previous = comments.find(c => c.user.type === 'Bot' && c.body.startsWith(marker));
            if (previous) {
              await github.rest.issues.updateComment({ owner, repo, comment_id: previous.id, body });
            } else {
              await github.rest.issues.createComment({ owner, repo, issue_number, body });
            }
